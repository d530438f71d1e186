"""Training-time networks of CDM (torch): SDF nets, denoiser, classifier, training, export.

Files, in the order data flows through them:
  features.py     NumPy-only input layouts shared with the runtime (quaternion -> rotation,
                  SDF feature vector)
  data.py         dataset windows in memory; targets X^[0] and per-batch inputs
  sdf.py          LinkSDF: seven per-link SDF MLPs (paper eq. 8); sdf_data.py its exact
                  training points and metrics
  denoiser.py     eps_theta with encode (once per inference) / step (per DDIM step)
  classifier.py   single/dual contact-state classifier g_psi
  layers.py       MLP, Fourier features, timestep embedding
  parts.py        the four trainable parts: batches, losses, validation, defaults
  train.py        the shared loop: AdamW, warm-up + cosine, EMA, checkpoints, resume
  validation.py   null-conditioned DDIM sampling and M-RMSE / surface distance
  checkpoint.py   atomic checkpoint files
  export.py       ONNX export, check against torch, model card
  train_cli.py, export_cli.py   `cdm train`, `cdm export`

The noise schedule and the DDIM sampler are in `cdm_ros/diffusion.py` (NumPy, shared
with the runtime). Nothing here is imported at run time except `features.py`.
"""
