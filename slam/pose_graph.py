"""Pose graph of keyframes: odometry and loop edges, robust optimisation.

Nodes are keyframe poses ``T_world_keyframe``. An edge (i, j) says keyframe j sits at
``T_i_j`` in keyframe i's camera, with an information matrix in the order
(rx, ry, rz, tx, ty, tz) (Open3D's and GTSAM's tangent order). Odometry edges link
consecutive keyframes (the poses they were integrated with: vision alone, or the fusion
filter's poses with wheels and IMU); loop edges come from place recognition and are the
ones a robust optimiser may discount.

Two optimisers, chosen by ``backend``: Open3D's Levenberg-Marquardt, or GTSAM's
(``bench/global_consistency.py`` compares them). Both can discount loop edges robustly
(``robust=True``: Open3D's line process, GTSAM's Cauchy kernel), but a kernel sized by an
edge's own noise also discounts a true loop after a long drift (tens of centimetres against
millimetre-level ICP information); by default the graph is plain least squares and loops are
screened before they enter it (``slam.loop_closure``: verification, a drift bound, a second
consistent match).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import open3d as o3d

from slam.types import InputError

EDGE_KINDS = ("odometry", "loop", "relocalization")


@dataclass(frozen=True)
class Edge:
    i: int
    j: int
    T_i_j: npt.NDArray[np.float64]
    information: npt.NDArray[np.float64]  # (6, 6), (rx, ry, rz, tx, ty, tz)
    kind: str = "odometry"

    @property
    def robust(self) -> bool:
        return self.kind != "odometry"


def edge_residual(T_world_i: npt.NDArray[np.float64], T_world_j: npt.NDArray[np.float64], T_i_j: npt.NDArray[np.float64]) -> tuple[float, float]:
    """(metres, degrees) between the relative pose the nodes have and the one the edge says."""
    E = np.linalg.inv(T_i_j) @ np.linalg.inv(T_world_i) @ T_world_j
    c = max(-1.0, min(1.0, 0.5 * (float(np.trace(E[:3, :3])) - 1.0)))
    return float(np.linalg.norm(E[:3, 3])), math.degrees(math.acos(c))


class PoseGraph:
    """Keyframe poses and the edges between them."""

    def __init__(self, backend: str = "open3d", loop_kernel_m: float = 0.05, robust: bool = False) -> None:
        if backend not in ("open3d", "gtsam"):
            raise InputError(f"unknown pose-graph backend {backend!r}; choose open3d or gtsam")
        self.backend = backend
        self.loop_kernel_m = loop_kernel_m
        self.robust = robust
        self.poses: list[npt.NDArray[np.float64]] = []
        self.edges: list[Edge] = []

    def __len__(self) -> int:
        return len(self.poses)

    def add_node(self, T_world_node: npt.NDArray[np.float64]) -> int:
        self.poses.append(np.array(T_world_node, dtype=np.float64))
        return len(self.poses) - 1

    def add_edge(self, edge: Edge) -> None:
        if not (0 <= edge.i < len(self.poses) and 0 <= edge.j < len(self.poses)):
            raise InputError(f"edge ({edge.i}, {edge.j}) names a node the graph does not have ({len(self.poses)} nodes)")
        if edge.kind not in EDGE_KINDS:
            raise InputError(f"unknown edge kind {edge.kind!r}; choose one of {', '.join(EDGE_KINDS)}")
        self.edges.append(edge)

    def remove_edge(self, edge: Edge) -> None:
        self.edges = [e for e in self.edges if e is not edge]

    def residual(self, edge: Edge, poses: list[npt.NDArray[np.float64]] | None = None) -> tuple[float, float]:
        P = self.poses if poses is None else poses
        return edge_residual(P[edge.i], P[edge.j], edge.T_i_j)

    def optimize(self, fixed: int = 0) -> list[npt.NDArray[np.float64]]:
        """Optimised poses (the graph's own are not changed; assign ``poses`` to keep them)."""
        if len(self.poses) < 2 or all(e.kind == "odometry" for e in self.edges):
            return [p.copy() for p in self.poses]
        if self.backend == "gtsam":
            return self._optimize_gtsam(fixed)
        return self._optimize_open3d(fixed)

    def _optimize_open3d(self, fixed: int) -> list[npt.NDArray[np.float64]]:
        reg = o3d.pipelines.registration
        g = reg.PoseGraph()
        for T in self.poses:
            g.nodes.append(reg.PoseGraphNode(T))
        for e in self.edges:
            # Open3D's edge (source, target) holds the transform of source points into target: T_i_j for source j
            g.edges.append(reg.PoseGraphEdge(e.j, e.i, e.T_i_j, e.information, uncertain=self.robust and e.robust))
        option = reg.GlobalOptimizationOption(
            max_correspondence_distance=self.loop_kernel_m, edge_prune_threshold=0.25,
            preference_loop_closure=1.0, reference_node=fixed,
        )
        level = o3d.utility.get_verbosity_level()
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        try:
            reg.global_optimization(
                g, reg.GlobalOptimizationLevenbergMarquardt(), reg.GlobalOptimizationConvergenceCriteria(), option
            )
        finally:
            o3d.utility.set_verbosity_level(level)
        return [np.array(n.pose) for n in g.nodes]

    def _optimize_gtsam(self, fixed: int) -> list[npt.NDArray[np.float64]]:
        import gtsam  # optional: only this backend needs it

        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        for k, T in enumerate(self.poses):
            values.insert(k, gtsam.Pose3(T))
        graph.add(gtsam.PriorFactorPose3(fixed, gtsam.Pose3(self.poses[fixed]), gtsam.noiseModel.Constrained.All(6)))
        for e in self.edges:
            info = 0.5 * (e.information + e.information.T) + 1e-9 * np.eye(6)
            noise = gtsam.noiseModel.Gaussian.Information(info)
            if self.robust and e.robust:
                # the kernel's width in whitened units: a loop edge's typical error over its own sigma
                sigma = 1.0 / math.sqrt(max(float(np.min(np.diag(info)[3:])), 1e-12))
                noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(max(1.0, self.loop_kernel_m / sigma)), noise)
            graph.add(gtsam.BetweenFactorPose3(e.i, e.j, gtsam.Pose3(e.T_i_j), noise))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(100)
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        return [result.atPose3(k).matrix() for k in range(len(self.poses))]

    # -- persistence, for offline comparison of the optimisers ---------------------------------
    def to_arrays(self) -> dict[str, npt.NDArray]:
        return {
            "poses": np.array(self.poses).reshape(-1, 4, 4),
            "edge_ij": np.array([(e.i, e.j) for e in self.edges], dtype=np.int64).reshape(-1, 2),
            "edge_T": np.array([e.T_i_j for e in self.edges]).reshape(-1, 4, 4),
            "edge_info": np.array([e.information for e in self.edges]).reshape(-1, 6, 6),
            "edge_kind": np.array([EDGE_KINDS.index(e.kind) for e in self.edges], dtype=np.int64),
        }

    @classmethod
    def from_arrays(cls, a: dict[str, npt.NDArray], backend: str = "open3d", loop_kernel_m: float = 0.05) -> "PoseGraph":
        g = cls(backend, loop_kernel_m)
        for T in a["poses"]:
            g.add_node(T)
        for (i, j), T, info, k in zip(a["edge_ij"], a["edge_T"], a["edge_info"], a["edge_kind"]):
            g.add_edge(Edge(int(i), int(j), T, info, EDGE_KINDS[int(k)]))
        return g
