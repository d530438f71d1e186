"""ONNX export of the trained networks, the model card, and an ONNX-vs-torch check.

`export_models(ckpt_dir, out_dir)` writes into out_dir:
  sdf.onnx          points_base (N, 3), link_pos (7, 3), link_rot (7, 3, 3)
                    -> distance (N, 7) m, direction (N, 7, 3) base_link
  encoder.onnx      global_features (B, 843), history (B, P, 3) -> cond (B, C)
  denoiser.onnx     x_k (B, P, 3), sdf_feat (B, P, 28), cond (B, C), k (B,) int64 -> eps (B, P, 3)
  encoder_nosdf.onnx, denoiser_nosdf.onnx   the Experiment #2 variant (no sdf_feat input)
  classifier.onnx   global_features (B, 843) -> logits (B, 2) [single, dual]
  normalization.json, model_card.json (everything the runtime needs to know)

The SDF ensemble is exported in a form that suits ONNX Runtime: the seven per-link MLPs
become grouped 1x1 convolutions over the points (one node per layer, bias and ReLU
fused by ORT) instead of batched matmuls (which pay extra broadcast Add nodes); the
weights are the same numbers, re-laid out (checked against torch on every export).
"""

from __future__ import annotations

import json
import platform
import shutil
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from cdm_ros.constants import DDIM_STEPS, DDIM_TAIL, N_SAMPLES, WINDOW_STEPS
from cdm_ros.diffusion import DEFAULT_CLIP_SAMPLE, DDIMSampler, NoiseSchedule
from cdm_ros.files import write_json_atomic
from cdm_ros.model import checkpoint
from cdm_ros.model.classifier import CLASS_NAMES
from cdm_ros.model.denoiser import Denoiser
from cdm_ros.model.features import SDF_FEATURE_DIM
from cdm_ros.model.sdf import GAP_EPS_M, NORMAL_EPS, LinkSDF
from cdm_ros.observation import GLOBAL_FEATURE_DIM, N_LINKS

OPSET = 17
MODEL_CARD_VERSION = 1
CHECK_TOLERANCE = 1e-4
"""Largest |ONNX - torch| accepted on random inputs (float32)."""


# --- export views of the networks -----------------------------------------------------------
class SdfExport(nn.Module):
    """LinkSDF.forward for one observation, as grouped 1x1 convolutions over points.

    Same numbers as LinkSDF: the Fourier normalisation is folded into the first conv.
    """

    def __init__(self, sdf: LinkSDF) -> None:
        super().__init__()
        L = N_LINKS
        lo, hi = sdf.box_lo.reshape(L, 3), sdf.box_hi.reshape(L, 3)
        self.register_buffer("lo", lo.reshape(1, 3 * L, 1).clone())
        self.register_buffer("hi", hi.reshape(1, 3 * L, 1).clone())
        # phase_l = ((x - c_l) * s_l) @ F + shift = x @ (s_l F) + (shift - (c_l s_l) @ F)
        center, scale = sdf.center.reshape(L, 3), sdf.inv_half.reshape(L, 3)
        w = scale[:, :, None] * sdf.fourier  # (L, 3, 6 n_freq)
        b = sdf.shift - (center * scale) @ sdf.fourier  # (L, 6 n_freq)
        self.register_buffer("w0", w.transpose(1, 2).reshape(-1, 3, 1).clone())
        self.register_buffer("b0", b.reshape(-1).clone())
        self.layers = []
        for i, (wt, bias) in enumerate(zip(sdf.weights, sdf.biases)):
            d_in, d_out = wt.shape[1:]
            self.register_buffer(f"w{i + 1}", wt.detach().transpose(1, 2)
                                 .reshape(L * d_out, d_in, 1).clone())
            self.register_buffer(f"b{i + 1}", bias.detach().reshape(-1).clone())
            self.layers.append(i + 1)

    def forward(self, points_base: torch.Tensor, link_pos: torch.Tensor,
                link_rot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        L = N_LINKS
        rows = link_rot.transpose(1, 2).reshape(3 * L, 3)  # R_l^T stacked
        offset = (link_pos.unsqueeze(1) @ link_rot).reshape(1, 3 * L, 1)  # R_l^T p_l
        x = (rows @ points_base.T).unsqueeze(0) - offset  # (1, 21, N) link frames
        inside = torch.maximum(torch.minimum(x, self.hi), self.lo)
        h = torch.sin(nn.functional.conv1d(inside, self.w0, self.b0, groups=L))
        last = self.layers[-1]
        for i in self.layers:
            h = nn.functional.conv1d(h, getattr(self, f"w{i}"), getattr(self, f"b{i}"),
                                     groups=L)
            if i < last:
                h = torch.relu(h)
        h = h.reshape(L, 4, -1)
        d_in, normal = h[:, :1], h[:, 1:]
        normal = normal / torch.sqrt((normal * normal).sum(1, keepdim=True) + NORMAL_EPS)
        gap_vec = (inside - x).reshape(L, 3, -1)
        gap = torch.sqrt((gap_vec * gap_vec).sum(1, keepdim=True) + GAP_EPS_M**2) - GAP_EPS_M
        g = link_rot @ (-torch.sign(d_in) * normal)  # (L, 3, N) base_link
        return (d_in + gap)[:, 0].T, g.permute(2, 0, 1)


class EncoderExport(nn.Module):
    def __init__(self, denoiser: Denoiser) -> None:
        super().__init__()
        self.denoiser = denoiser

    def forward(self, global_features: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        return self.denoiser.encode(global_features, history)


class StepExport(nn.Module):
    def __init__(self, denoiser: Denoiser) -> None:
        super().__init__()
        self.denoiser = denoiser

    def forward(self, x_k: torch.Tensor, sdf_feat: torch.Tensor, cond: torch.Tensor,
                k: torch.Tensor) -> torch.Tensor:
        return self.denoiser.step(x_k, sdf_feat, cond, k)


class StepNoSdfExport(StepExport):
    def forward(self, x_k: torch.Tensor, cond: torch.Tensor,  # type: ignore[override]
                k: torch.Tensor) -> torch.Tensor:
        return self.denoiser.step(x_k, None, cond, k)


# --- I/O specifications (also written to the model card) -------------------------------------
def io_specs(cond_dim: int) -> dict[str, dict]:
    """name -> {"inputs": [...], "outputs": [...]}: ONNX names, shapes (symbolic axes as
    strings), dtypes, meanings. The runtime builds its feeds from these."""
    f32, i64 = "float32", "int64"

    def t(name, shape, dtype, doc):
        return {"name": name, "shape": shape, "dtype": dtype, "doc": doc}

    gf = t("global_features", ["B", GLOBAL_FEATURE_DIM], f32,
           "observation.global_features(wrench, q, link_pos, link_quat, norm)")
    history = t("history", ["B", "P", 3], f32,
                "X_hat_Ts normalised (previous samples, or N(0, I) for null-conditioning)")
    cond = t("cond", ["B", cond_dim], f32, "conditioning vector (encoder output)")
    x_k = t("x_k", ["B", "P", 3], f32, "noisy points x^[k], normalised")
    k = t("k", ["B"], i64, "diffusion step k in 1..K (the same for all points)")
    eps = t("eps", ["B", "P", 3], f32, "predicted noise")
    sdf_feat = t("sdf_feat", ["B", "P", SDF_FEATURE_DIM], f32,
                 "features.sdf_feature_vector(sdf distance, direction) at the de-normalised "
                 "x_k")
    return {
        "sdf": {"inputs": [t("points_base", ["N", 3], f32, "points, base_link (m)"),
                           t("link_pos", [N_LINKS, 3], f32, "link origins, base_link (m)"),
                           t("link_rot", [N_LINKS, 3, 3], f32,
                             "link rotations R (v_base = R v_link), "
                             "features.quat_to_rotation(link_quat)")],
                "outputs": [t("distance", ["N", N_LINKS], f32,
                              "signed distance to each link (m), negative inside"),
                            t("direction", ["N", N_LINKS, 3], f32,
                              "unit vector toward each link's nearest surface point, "
                              "base_link")]},
        "encoder": {"inputs": [gf, history], "outputs": [cond]},
        "denoiser": {"inputs": [x_k, sdf_feat, cond, k], "outputs": [eps]},
        "encoder_nosdf": {"inputs": [gf, history], "outputs": [cond]},
        "denoiser_nosdf": {"inputs": [x_k, cond, k], "outputs": [eps]},
        "classifier": {"inputs": [gf],
                       "outputs": [t("logits", ["B", len(CLASS_NAMES)], f32,
                                     f"logits over {list(CLASS_NAMES)}")]},
    }


def example_inputs(name: str, cond_dim: int, n_points: int = N_SAMPLES, batch: int = 2,
                   seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Random inputs of the right shapes (for tracing and checking)."""
    g = torch.Generator().manual_seed(seed)

    def randn(*shape):
        return torch.randn(*shape, generator=g)

    if name == "sdf":
        rot = torch.linalg.qr(randn(N_LINKS, 3, 3))[0]
        points = randn(n_points, 3) * 0.4 + torch.tensor([0.0, 0.0, 0.4])
        return points, randn(N_LINKS, 3) * 0.3, rot
    if name in ("encoder", "encoder_nosdf"):
        return randn(batch, GLOBAL_FEATURE_DIM), randn(batch, n_points, 3)
    k = torch.randint(1, 1001, (batch,), generator=g)
    x_k, cond = randn(batch, n_points, 3), randn(batch, cond_dim)
    if name == "denoiser":
        sdf_feat = torch.cat([randn(batch, n_points, N_LINKS, 1) * 0.1,
                              nn.functional.normalize(randn(batch, n_points, N_LINKS, 3),
                                                      dim=-1)], -1).flatten(-2)
        return x_k, sdf_feat, cond, k
    if name == "denoiser_nosdf":
        return x_k, cond, k
    if name == "classifier":
        return (randn(batch, GLOBAL_FEATURE_DIM),)
    raise KeyError(name)


def export_network(module: nn.Module, spec: dict, args: tuple, path: Path) -> None:
    """torch.onnx.export with the spec's names and its symbolic axes made dynamic."""
    names_in = [i["name"] for i in spec["inputs"]]
    names_out = [o["name"] for o in spec["outputs"]]
    dynamic = {}
    for io in spec["inputs"] + spec["outputs"]:
        axes = {i: a for i, a in enumerate(io["shape"]) if isinstance(a, str)}
        if axes:
            dynamic[io["name"]] = axes
    module.eval()
    # The TorchScript exporter (dynamo=False) needs no onnxscript; torch >= 2.9 warns
    # that it is the legacy path, which is all it says.
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(module, args, str(path), input_names=names_in,
                          output_names=names_out, dynamic_axes=dynamic,
                          opset_version=OPSET, dynamo=False)


def check_onnx(reference: nn.Module, path: Path, spec: dict, args: tuple) -> float:
    """Max |ONNX Runtime - reference torch network| over all outputs for inputs `args`."""
    import onnxruntime as ort  # export-time check only

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feed = {i["name"]: a.numpy() for i, a in zip(spec["inputs"], args)}
    got = session.run(None, feed)
    with torch.no_grad():
        ref = reference(*args)
    ref = ref if isinstance(ref, tuple) else (ref,)
    return max(float(np.abs(g - r.numpy()).max()) for g, r in zip(got, ref))


def export_views(networks: dict[str, nn.Module]
                 ) -> dict[str, tuple[nn.Module, nn.Module]]:
    """ONNX file stem -> (module to export, torch reference with the same signature),
    for the trained networks present. The SDF's reference is the training-time LinkSDF,
    so the check covers the re-layout into convolutions too."""
    views: dict[str, tuple[nn.Module, nn.Module]] = {}
    if "sdf" in networks:
        views["sdf"] = (SdfExport(networks["sdf"]), networks["sdf"])
    for suffix in ("", "_nosdf"):
        net = networks.get("denoiser" + suffix)
        if net is not None:
            step = StepExport(net) if not suffix else StepNoSdfExport(net)
            views["encoder" + suffix] = (EncoderExport(net),) * 2
            views["denoiser" + suffix] = (step, step)
    if "classifier" in networks:
        views["classifier"] = (networks["classifier"],) * 2
    return views


def export_and_check(networks: dict[str, nn.Module], out_dir: Path) -> dict[str, dict]:
    """Write <stem>.onnx for every network; returns stem -> {file, inputs, outputs,
    max_abs_diff} (raises if a check exceeds CHECK_TOLERANCE)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    result = {}
    for stem, (module, reference) in export_views(networks).items():
        cond_dim = module.denoiser.cond_dim if hasattr(module, "denoiser") else 0
        spec = io_specs(cond_dim)[stem]
        path = out_dir / f"{stem}.onnx"
        export_network(module, spec, example_inputs(stem, cond_dim), path)
        # checked on other shapes than the traced ones: the dynamic axes must work too
        check_args = example_inputs(stem, cond_dim, n_points=17, batch=3, seed=1)
        diff = check_onnx(reference, path, spec, check_args)
        if not diff <= CHECK_TOLERANCE:
            raise RuntimeError(f"{path}: ONNX differs from torch by {diff:.2e}")
        result[stem] = {"file": path.name, **spec, "max_abs_diff": diff}
    return result


def versions() -> dict:
    import onnx
    import onnxruntime

    return {"torch": torch.__version__, "onnx": onnx.__version__,
            "onnxruntime": onnxruntime.__version__, "numpy": np.__version__,
            "python": platform.python_version(), "opset": OPSET}


def sampler_card(schedule: NoiseSchedule) -> dict:
    """The sampler of these models, as the runtime builds it back
    (`diffusion.sampler_from_config`): deterministic DDIM, constants.DDIM_STEPS uniform
    steps and the DDIM_TAIL ones, clip_sample; with the number of samples and the form of
    the null history."""
    sampler = DDIMSampler(schedule, DDIM_STEPS, clip_sample=DEFAULT_CLIP_SAMPLE, tail=DDIM_TAIL)
    return {**sampler.config(), "n_samples": N_SAMPLES,
            "null_history": "history ~ N(0, I), shape (B, n_samples, 3)"}


def copy_normalization(ckpt_dir: Path, out_dir: Path) -> None:
    shutil.copyfile(Path(ckpt_dir) / "normalization.json", Path(out_dir) / "normalization.json")


def _started_from(folder: Path, part: str) -> dict:
    """What a fine-tuned part started from (`cdm train --init-from`): the folder and, when
    it is still there, that run's steps, training time and data. Chains of starts are
    followed, so the card counts all the training a network has had."""
    out: dict = {"folder": str(folder)}
    metrics_path = folder / part / "metrics.json"
    if metrics_path.exists():
        metrics = json.loads(metrics_path.read_text())
        out.update(steps=metrics.get("steps"), train_time_s=metrics.get("train_time_s"),
                   data=(metrics.get("config") or {}).get("data", {}).get("folder"))
    ckpt = folder / part / checkpoint.CKPT_NAME
    if ckpt.exists():
        earlier = checkpoint.load(ckpt)["settings"].get("init_from")
        if earlier:
            out["started_from"] = _started_from(Path(earlier), part)
    return out


def robot_surface_card(sdf: nn.Module | None, seed: int = 0) -> dict:
    """Where the link surfaces come from, and how well the SDF networks know them: mean
    |d - d_true| (mm) per link on the shell (|d_true| < 2 mm) and within 2 cm of it, on
    fresh points (exact distances of `robot/mesh_geometry.py`)."""
    from cdm_ros.model.sdf_data import sample_sdf_points, sdf_metrics
    from cdm_ros.robot.loaders import KINOVA_SOURCE
    from cdm_ros.robot.surface import robot_surface

    card: dict = {"source": KINOVA_SOURCE,
                  "derivation": "cdm_ros/robot/shells.py (outer shell of each STL)"}
    if sdf is not None:
        data = sample_sdf_points(robot_surface(), 4000, 500, np.random.default_rng(seed))
        with torch.no_grad():
            d, g = sdf.query_link(torch.from_numpy(data["x"]))
        rows = sdf_metrics(d.numpy(), g.numpy(), data)
        card["sdf_error_mm"] = {key: [round(r[key], 4) for r in rows]
                                for key in ("mae_shell_mm", "mae_2cm_mm")}
        card["sdf_error_mm"]["mean"] = {key: round(float(np.mean([r[key] for r in rows])), 4)
                                        for key in ("mae_shell_mm", "mae_2cm_mm")}
    return card


def write_model_card(out_dir: Path, onnx_files: dict, parts: dict, schedule: NoiseSchedule | None,
                     dataset: dict | None, robot_surface: dict | None = None) -> dict:
    """model_card.json: files with I/O names and shapes, architectures, parameter counts,
    schedule and sampler, dataset, training steps/time and held-out metrics, versions."""
    card = {
        "format_version": MODEL_CARD_VERSION,
        "paper": "CDM: Contact Diffusion Model for Multi-Contact Point Localization (ICRA 2025)",
        "networks": onnx_files,
        "parts": parts,
        "schedule": None if schedule is None else schedule.config(),
        "sampler": None if schedule is None else sampler_card(schedule),
        "observation": {"window_steps": WINDOW_STEPS, "global_feature_dim": GLOBAL_FEATURE_DIM,
                        "sdf_feature_dim": SDF_FEATURE_DIM,
                        "normalization": "normalization.json"},
        "classifier_labels": list(CLASS_NAMES),
        "dataset": dataset,
        "robot_surface": robot_surface,
        "versions": versions(),
        "runtime_hint": {"onnxruntime_intra_op_num_threads": 1,
                         "why": "single-step graphs are latency-bound; a second thread "
                                "adds synchronisation and tail latency on 2 shared cores"},
    }
    write_json_atomic(Path(out_dir) / "model_card.json", card, sort_keys=False)
    return card


def networks_param_counts(networks: dict[str, nn.Module]) -> dict[str, int]:
    counts = {}
    for name, net in networks.items():
        counts[name] = sum(p.numel() for p in net.parameters())
        if isinstance(net, Denoiser):
            enc = sum(p.numel() for m in (net.obs_mlp, net.history_mlp, net.cond_mlp)
                      for p in m.parameters())
            counts[f"{name}.encode"] = enc
            counts[f"{name}.step"] = counts[name] - enc
    return counts



def export_models(ckpt_dir: Path, out_dir: Path) -> dict:
    """Export every trained part found in ckpt_dir (a `cdm train --out` folder) to
    out_dir, with normalization.json and model_card.json; returns the card."""
    from cdm_ros.model.parts import PART_NAMES, load_trained  # heavy: only when exporting

    ckpt_dir, out_dir = Path(ckpt_dir), Path(out_dir)
    networks, parts, schedule, dataset = {}, {}, None, None
    for part in PART_NAMES:
        try:
            net, settings = load_trained(ckpt_dir, part)
        except FileNotFoundError:
            continue
        networks[part] = net
        metrics_path = ckpt_dir / part / "metrics.json"
        metrics = json.loads(metrics_path.read_text()) if metrics_path.exists() else {}
        parts[part] = {
            "config": settings["config"], "hyper": settings["hyper"], "seed": settings["seed"],
            "steps": metrics.get("steps"), "train_time_s": metrics.get("train_time_s"),
            "steps_per_s": metrics.get("steps_per_s"), "batch": metrics.get("batch"),
            "validation": metrics.get("validation"),
        }
        if settings.get("init_from"):
            parts[part]["started_from"] = _started_from(Path(settings["init_from"]), part)
        if "schedule" in settings["config"]:
            schedule = NoiseSchedule.from_config(settings["config"]["schedule"])
        dataset = settings["config"].get("data", dataset)
    if not networks:
        raise FileNotFoundError(f"no trained parts in {ckpt_dir}")
    counts = networks_param_counts(networks)
    for part in parts:
        parts[part]["params"] = counts[part]
        for sub in ("encode", "step"):
            if f"{part}.{sub}" in counts:
                parts[part][f"params_{sub}"] = counts[f"{part}.{sub}"]
    onnx_files = export_and_check(networks, out_dir)
    copy_normalization(ckpt_dir, out_dir)
    return write_model_card(out_dir, onnx_files, parts, schedule, dataset,
                            robot_surface_card(networks.get("sdf")))
