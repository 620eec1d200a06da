# Type stub of the compiled module dexman._core (crates/dexman-py), written by
# tools/gen_stub.py from the module's signatures: rerun it after changing a binding. Users call
# the façades (dexman.geom, dexman.robot, dexman.sim), which check and convert arguments; these
# functions expect C-contiguous float64 arrays (int64 faces, bool masks) of the shapes noted.
import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]
U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]
U32 = npt.NDArray[np.uint32]

__version__: str

def add(t_pred: F64, t_gt: F64, model_points: F64, align: bool) -> F64:
    """`(L,)` metres."""

def add_s(t_pred: F64, t_gt: F64, model_points: F64, align: bool) -> F64:
    """`(L,)` metres."""

def affine_align(d_src: F64, d_dst: F64, mask: B | None = None) -> tuple[float, float]:
    """`(alpha, beta)` with `alpha · d_src + beta ≈ d_dst`."""

def align_first_frame(t_pred: F64, t_gt: F64) -> F64:
    """`(L, 4, 4)`."""

def auc(
    values: F64, min_threshold: float, max_threshold: float, higher_is_better: bool
) -> float: ...
def closest_points_on_mesh(points: F64, vertices: F64, faces: I64) -> tuple[F64, F64, I64, F64]:
    """`(points (N, 3), distance (N,), triangle (N,) int64, normal (N, 3))`."""

def contact_pairs(
    keypoints: F64, objects: list[F64], poses: F64, thresholds: F64
) -> tuple[I64, I64, I64, I64, F64]:
    """`(frame, keypoint, object, vertex, distance)`, each `(P,)` (int64 but the last)."""

def estimate_normals(points: F64, k: int) -> F64:
    """`(N, 3)` unit normals (zero where the neighbourhood is degenerate)."""

def failure_rate(
    t_pred: F64,
    t_gt: F64,
    vertices: F64,
    masks: B,
    k: F64,
    valid: B | None,
    iou_threshold: float,
    align: bool,
) -> tuple[float, F64, B]:
    """`(rate, iou (L,), failed (L,) bool)`."""

def fit_plane(points: F64) -> tuple[F64, float]:
    """`(normal (3,), offset)` of the plane `n · x + d = 0`."""

def fit_plane_ransac(
    points: F64, threshold: float, max_iterations: int, confidence: float, seed: int
) -> tuple[F64, float, B]:
    """`(normal (3,), offset, inliers (N,) bool)`."""

def fuse_tsdf(
    depth: F64,
    labels: U8,
    t_cam_vol: F64,
    k: F64,
    origin: list[float],
    voxel: float,
    dims: list[int],
    trunc: float,
) -> tuple[F32, F32, U32]:
    """`(tsdf, weight, free)`, each of the grid's `dims`."""

def get_num_threads() -> int: ...
def hand_width_scale(hand_points: F64, depth_points: F64) -> float: ...
def icp(
    source: F64,
    target: F64,
    init: F64,
    max_correspondence_distance: float,
    max_iterations: int,
    tolerance: float,
    target_normals: F64 | None = None,
    normal_neighbours: int = 16,
) -> tuple[F64, float, float, int, bool]:
    """`(T (4, 4), fitness, rmse, iterations, converged)`."""

def kabsch(p: F64, q: F64, weights: F64 | None = None) -> F64:
    """`T (4, 4)` with `T @ [p, 1] ≈ [q, 1]`."""

def kabsch_ransac(
    p: F64, q: F64, threshold: float, max_iterations: int, confidence: float, seed: int
) -> tuple[F64, B]:
    """`(T (4, 4), inliers (N,) bool)`."""

def mask_iou(mask_pred: B, mask_gt: B) -> F64:
    """`(L,)`."""

def nearest_vertices(points: F64, vertices: F64) -> tuple[I64, F64]:
    """`(index (N,) int64, distance (N,))`."""

def rasterize(vertices: F64, faces: I64, t: F64, k: F64, height: int, width: int) -> tuple[F64, B]:
    """`(depth, mask)`, each `(H, W)` for a `(4, 4)` pose or `(L, H, W)` for `(L, 4, 4)` poses."""

def register_batch(
    p: F64, q: F64, weights: F64 | None = None, with_scale: bool = False
) -> tuple[F64, F64, list[Exception | None]]:
    """`(T (B, 4, 4), scale (B,), errors: list[DexmanError | None])`; a frame whose fit failed
    holds NaN and its exception (naming the frame), so that the façade can raise it or go on.
    """

def rollout_objects(
    table: list[float] | None,
    objects: list[tuple[F64, I64, F64, float, bool, list[F64] | None]],
    steps: int,
) -> F64:
    """Object poses `(steps + 1, O, 4, 4)` of a world of a table (`[height, cx, cy, sx, sy,
    thickness]` or None) and objects `(vertices, faces, T (4,4), density, decompose, parts)`.
    """

def sample_stable_pose(
    vertices: F64,
    t_init: F64,
    table_height: float,
    n_samples: int,
    max_angle: float,
    steps: int,
    seed: int,
    stable_angle: float,
    density: float,
) -> tuple[F64, bool, float, int, F64, F64, F64, B]:
    """`(T, stable, deviation, chosen, starts (K,4,4), ends (K,4,4),
    figures (K,5) = perturbation, settle angle, speed, angular speed, deviation; stable (K,))`.
    """

def set_num_threads(n: int | None = None) -> None:
    """`None` returns to `DEXMAN_NUM_THREADS` or all cores."""

def silhouette(vertices: F64, t: F64, k: F64, height: int, width: int) -> B:
    """`(H, W)` bool."""

def temporal_stability(t_pred: F64, t_gt: F64, align: bool) -> tuple[float, float, F64]:
    """`(mean, std, scores (L - 1,))`."""

def umeyama(p: F64, q: F64, weights: F64 | None = None) -> tuple[F64, float]:
    """`(T (4, 4) = [[s R, t], [0, 1]], s)`."""

def unproject_depth(depth_map: F64, k: F64, mask: B | None = None) -> F64:
    """`(M, 3)` camera-frame points, row-major pixel order."""

def vsd(
    t_pred: F64,
    t_gt: F64,
    vertices: F64,
    faces: I64,
    depth: F64,
    masks: B,
    k: F64,
    delta: float,
    align: bool,
) -> F64:
    """`(L,)` scores in `[0, 1]`."""

class RobotModel:
    """The kinematic tree of a robot read from MJCF (see `dexman.robot.Robot`)."""
    @property
    def body_names(self) -> list[str]: ...
    @property
    def body_parents(self) -> list[int]: ...
    @property
    def dof(self) -> int: ...
    def fk(self, q: F64) -> F64: ...
    @staticmethod
    def from_file(path: str) -> RobotModel: ...
    @staticmethod
    def from_string(text: str, name: str) -> RobotModel: ...
    def geoms(
        self,
    ) -> list[
        tuple[
            int,
            str,
            tuple[float, float, float],
            tuple[float, float, float],
            tuple[float, float, float, float],
        ]
    ]: ...
    def ik(
        self,
        targets: F64,
        sites: list[int],
        joints: list[int],
        q_init: F64,
        trajectory: bool,
        pos_tolerance: float,
        rot_tolerance: float,
        max_iterations: int,
        restarts: int,
        seed: int,
    ) -> tuple[F64, F64, F64, B]: ...
    @property
    def joint_names(self) -> list[str]: ...
    @property
    def limits(self) -> F64: ...
    def site_jacobians(self, q: F64, sites: list[int]) -> F64: ...
    def site_joints(self, site: int) -> list[int]: ...
    @property
    def site_names(self) -> list[str]: ...
    def site_poses(self, q: F64, sites: list[int]) -> F64: ...

class VecEnvCore:
    """N worlds of the robot, table and objects (see `dexman.sim.VecEnv`)."""
    def __init__(
        self,
        robot: RobotModel | None,
        base: F64,
        q0: F64,
        sites: list[int],
        contact_sites: list[int],
        gravity_compensation: bool,
        table: list[float] | None,
        objects: list[tuple[F64, I64, F64, float, bool, list[F64] | None]],
        num_envs: int,
        seed: int,
        object_pos_noise: float,
        object_yaw_noise: float,
        dt: float,
        substeps: int,
        solver_iterations: int,
        pgs_iterations: int,
        contact_prediction: float,
    ) -> None: ...
    def observe(self) -> tuple[F64, F64, F64, F64, F64, F64]: ...
    def reset(
        self, env_ids: list[int], q: F64 | None = None, object_poses: F64 | None = None
    ) -> None: ...
    def reset_counts(self) -> list[int]: ...
    def set_reset_counts(self, env_ids: list[int], counts: list[int]) -> None: ...
    @property
    def sizes(self) -> tuple[int, int, int, int, int]: ...
    def step(self, joint_targets: F64) -> None: ...
    def step_some(self, env_ids: list[int], joint_targets: F64) -> None: ...
