"""dob_node and cdm_node (and, with --qp-checker, qp_checker_node) in one process.

The same nodes, with their names, parameters, topics and /diagnostics, as the separate
executables; what changes is the path between the DOB and CDM: every estimate the DOB
publishes on /external_joint_torque and /external_base_wrench is also handed to
cdm_node in the same thread (`CdmInferenceNode.on_dob_output`, with the sample's q),
so cdm_node has no 1 kHz subscriptions and the estimates are neither serialized for
it nor taken from DDS. Every topic is still published (the recorder, RViz and any
other subscriber see what they see with separate processes).

Threads: dob_node and cdm_node share one executor (the DOB's callback calls cdm_node's
input handler; cdm_node's inference runs in its own worker thread, as always);
qp_checker_node, when composed, has an executor and a thread of its own and takes its
inputs from DDS as the separate node does, so a cloud's scoring (~190 QPs) never
delays the 1 kHz inputs. One Python process holds one GIL: the composition saves the
per-message cost of the hop but puts the DOB's Python beside the inference's;
`cdm demo --composition dob_cdm` and `cdm bench --only pipeline` (its `compositions`)
measure which wins on a machine (docs/eval/settings.md, "Composed pipeline").

Parameters: each node's own (`--help` lists them), given per node name in a parameter
file (config/cdm_ros.yaml: the launch file's `composition:=dob_cdm` passes it) or with
`-p` for every node of the process. Usage:
  composed_node [--qp-checker] [--ros-args --params-file FILE ...]
"""

from __future__ import annotations

import sys

from cdm_ros.nodes.common import BaseNode, node_help, run_nodes
from cdm_ros.runtime import topics as T

NAME = "composed_node"
QP_CHECKER_FLAG = "--qp-checker"


def build(with_qp_checker: bool) -> list[list[BaseNode]]:
    """The node groups: [dob_node, cdm_node linked to it] (+ [qp_checker_node])."""
    from cdm_ros.nodes.cdm_node import CdmInferenceNode
    from cdm_ros.nodes.dob_node import DobNode

    dob = DobNode()
    cdm = CdmInferenceNode(linked=True)
    dob.consumers.append(cdm.on_dob_output)
    groups: list[list[BaseNode]] = [[dob, cdm]]
    if with_qp_checker:
        from cdm_ros.nodes.qp_checker_node import QPCheckerNode

        groups.append([QPCheckerNode()])
    return groups


def composed_help(executable: str) -> str:
    from cdm_ros.nodes.cdm_node import CdmInferenceNode
    from cdm_ros.nodes.dob_node import DobNode
    from cdm_ros.nodes.qp_checker_node import QPCheckerNode

    doc = (__doc__ or "").strip().splitlines()[0]
    parts = [f"usage: {executable} [{QP_CHECKER_FLAG}] [--ros-args ...]", "", doc]
    for cls, name in ((DobNode, T.DOB_NODE), (CdmInferenceNode, T.CDM_NODE),
                      (QPCheckerNode, T.QP_CHECKER_NODE)):
        parts += ["", f"--- node {name} ---", node_help(cls, name, executable)]
    return "\n".join(parts)


def main(args: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if args is None else args)
    with_qp = QP_CHECKER_FLAG in argv
    argv = [a for a in argv if a != QP_CHECKER_FLAG]
    sys.exit(run_nodes(lambda: build(with_qp), NAME, argv, composed_help))


if __name__ == "__main__":
    main()
