# Type stub of the compiled module dexman._core (crates/dexman-py). Users call dexman.geom,
# which checks and converts arguments; these functions expect C-contiguous float64 arrays
# (int64 faces, bool masks) of the shapes noted.
import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]

__version__: str

def nearest_vertices(points: F64, vertices: F64) -> tuple[I64, F64]: ...
def closest_points_on_mesh(points: F64, vertices: F64, faces: I64) -> tuple[F64, F64, I64, F64]: ...
def contact_pairs(
    keypoints: F64, objects: list[F64], poses: F64, thresholds: F64
) -> tuple[I64, I64, I64, I64, F64]: ...
def kabsch(p: F64, q: F64, weights: F64 | None = None) -> F64: ...
def umeyama(p: F64, q: F64, weights: F64 | None = None) -> tuple[F64, float]: ...
def kabsch_ransac(
    p: F64, q: F64, threshold: float, max_iterations: int, confidence: float, seed: int
) -> tuple[F64, B]: ...
def register_batch(
    p: F64, q: F64, weights: F64 | None = None, with_scale: bool = False
) -> tuple[F64, F64, list[str | None]]: ...
def fit_plane(points: F64) -> tuple[F64, float]: ...
def fit_plane_ransac(
    points: F64, threshold: float, max_iterations: int, confidence: float, seed: int
) -> tuple[F64, float, B]: ...
def icp(
    source: F64,
    target: F64,
    init: F64,
    max_correspondence_distance: float,
    max_iterations: int,
    tolerance: float,
    target_normals: F64 | None = None,
    normal_neighbours: int = 16,
) -> tuple[F64, float, float, int, bool]: ...
def estimate_normals(points: F64, k: int) -> F64: ...
def rasterize(
    vertices: F64, faces: I64, t: F64, k: F64, height: int, width: int
) -> tuple[F64, B]: ...
def silhouette(vertices: F64, t: F64, k: F64, height: int, width: int) -> B: ...
def align_first_frame(t_pred: F64, t_gt: F64) -> F64: ...
def add_s(t_pred: F64, t_gt: F64, model_points: F64, align: bool) -> F64: ...
def add(t_pred: F64, t_gt: F64, model_points: F64, align: bool) -> F64: ...
def auc(
    values: F64, min_threshold: float, max_threshold: float, higher_is_better: bool
) -> float: ...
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
) -> F64: ...
def mask_iou(mask_pred: B, mask_gt: B) -> F64: ...
def failure_rate(
    t_pred: F64,
    t_gt: F64,
    vertices: F64,
    masks: B,
    k: F64,
    valid: B | None,
    iou_threshold: float,
    align: bool,
) -> tuple[float, F64, B]: ...
def temporal_stability(t_pred: F64, t_gt: F64, align: bool) -> tuple[float, float, F64]: ...
def affine_align(d_src: F64, d_dst: F64, mask: B | None = None) -> tuple[float, float]: ...
def unproject_depth(depth_map: F64, k: F64, mask: B | None = None) -> F64: ...
def hand_width_scale(hand_points: F64, depth_points: F64) -> float: ...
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
) -> tuple[F64, bool, float, int, F64, F64, F64, B]: ...
def rollout_objects(
    table: list[float] | None,
    objects: list[tuple[F64, I64, F64, float, bool]],
    steps: int,
) -> F64: ...
def set_num_threads(n: int | None = None) -> None: ...
def get_num_threads() -> int: ...

class RobotModel:
    """Kinematic tree read from MJCF; wrapped by dexman.robot.Robot."""

    @staticmethod
    def from_file(path: str) -> RobotModel: ...
    @staticmethod
    def from_string(text: str, name: str) -> RobotModel: ...
    @property
    def dof(self) -> int: ...
    @property
    def joint_names(self) -> list[str]: ...
    @property
    def body_names(self) -> list[str]: ...
    @property
    def site_names(self) -> list[str]: ...
    @property
    def body_parents(self) -> list[int]: ...
    @property
    def limits(self) -> F64: ...
    def site_joints(self, site: int) -> list[int]: ...
    def fk(self, q: F64) -> F64: ...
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
    def site_poses(self, q: F64, sites: list[int]) -> F64: ...
    def site_jacobians(self, q: F64, sites: list[int]) -> F64: ...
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

class VecEnvCore:
    """N worlds of robot, table and objects; wrapped by dexman.sim.VecEnv."""

    def __init__(
        self,
        robot: RobotModel | None,
        base: F64,
        q0: F64,
        sites: list[int],
        contact_sites: list[int],
        gravity_compensation: bool,
        table: list[float] | None,
        objects: list[tuple[F64, I64, F64, float, bool]],
        num_envs: int,
        seed: int,
        object_pos_noise: float,
        object_yaw_noise: float,
        dt: float,
        substeps: int,
        solver_iterations: int,
        pgs_iterations: int,
    ) -> None: ...
    @property
    def sizes(self) -> tuple[int, int, int, int, int]: ...
    def reset(
        self, env_ids: list[int], q: F64 | None = None, object_poses: F64 | None = None
    ) -> None: ...
    def step(self, joint_targets: F64) -> None: ...
    def observe(self) -> tuple[F64, F64, F64, F64, F64, F64]: ...
