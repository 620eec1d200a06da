"""Demonstrations: a video (file or folder of frames) with optional sidecars, or a mocap file.

A demo folder holds ``video.mp4`` (any of mp4/mov/avi/mkv/webm) or ``frames/`` (PNG/JPEG, in
name order), and optionally:

* ``intrinsics.json`` — ``{"K": 3×3, "fps": ...}`` (or ``fx, fy, cx, cy``); without it a
  pinhole with a 60° horizontal field of view is assumed and the demo says so;
* ``depth/`` — 16-bit PNGs in millimetres, one per frame, or overlapping chunks
  ``depth/chunk_KKK/`` listed in ``depth/chunks.json``; or ``depth.npz`` (``depth (T,H,W)`` m);
* ``masks/`` — object masks (PNG, non-zero = object), every frame or only the first;
  ``hand_masks/`` likewise for the hands; or ``box.json`` — ``{"box": [x0, y0, x1, y1]}``,
  the object's pixel box in the first frame;
* ``object.obj`` (or .ply/.stl/.glb) — the object mesh, metres, object frame;
* ``hands.npz`` — ``keypoints (T, 2, 21, 3)`` camera frame, metres, hands (left, right),
  MediaPipe order, and ``valid (T, 2)``;
* ``poses.npz`` — ``poses (T, 4, 4)`` object-to-camera;
* ``body.npz`` — ``hips (T, 2, 3)`` (left, right) and ``pelvis (T, 3)``, camera frame;
* ``task.txt`` — the task in words, the episodes' task.

Every file is read from inside the folder: a link that resolves outside it is refused
(:func:`inside`).

A bare video file is a demo without sidecars. A mocap file is an ``.npz`` with ``hands
(T, 2, 21, 3)`` in the simulator frame, ``object_vertices (V, 3)``, ``object_faces (F, 3)``,
``object_poses (T, 4, 4)`` (object-to-simulator), ``fps`` and optionally ``table_height`` and
``task`` (a string: the task in words); it skips perception.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dexman.errors import DemoError, InvalidInputError
from dexman.sources.find import VIDEO_EXTENSIONS, demo_digest, demo_id, find_demos

__all__ = [
    "VIDEO_EXTENSIONS",
    "Demo",
    "DemoError",
    "MocapDemo",
    "check_mesh",
    "demo_digest",
    "demo_id",
    "find_demos",
    "inside",
    "load_demo",
]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp")
MESH_EXTENSIONS = (".obj", ".ply", ".stl", ".glb", ".off")
DEFAULT_FOV = math.radians(60.0)


@dataclass
class Demo:
    """A video demonstration and its sidecars (see the module docstring).

    Frames are read lazily: :meth:`frames` yields ``(H, W, 3)`` uint8 RGB images.
    """

    path: Path
    name: str
    video: Path | None
    frame_files: list[Path]
    num_frames: int
    height: int
    width: int
    fps: float
    K: np.ndarray
    intrinsics_given: bool
    sidecars: dict[str, Path] = field(default_factory=dict)

    # -------------------------------------------------------------- frames

    def frames(self, start: int = 0, stop: int | None = None):
        """RGB frames ``(H, W, 3)`` uint8 from ``start`` to ``stop``."""
        import cv2

        stop = self.num_frames if stop is None else min(stop, self.num_frames)
        if self.video is None:
            for i in range(start, stop):
                img = cv2.imread(str(self.frame_files[i]), cv2.IMREAD_COLOR)
                if img is None:
                    raise DemoError(f"{self.frame_files[i]}: unreadable image (frame {i})")
                if img.shape[:2] != (self.height, self.width):
                    raise DemoError(
                        f"{self.frame_files[i]}: the image is {img.shape[:2]}, frame 0 is "
                        f"{(self.height, self.width)} (frame {i})"
                    )
                yield cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
            return
        cap = cv2.VideoCapture(str(self.video))
        try:
            if start:
                cap.set(cv2.CAP_PROP_POS_FRAMES, start)
            for i in range(start, stop):
                ok, img = cap.read()
                if not ok:
                    raise DemoError(
                        f"{self.video}: the video ends or breaks at frame {i} of {self.num_frames}"
                    )
                if img.shape[:2] != (self.height, self.width):
                    raise DemoError(f"{self.video}: frame {i} is {img.shape[:2]}, the video's "
                                    f"size {(self.height, self.width)}")  # fmt: skip
                yield cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        finally:
            cap.release()

    def read_frames(self) -> np.ndarray:
        """All frames ``(T, H, W, 3)`` uint8."""
        return np.stack(list(self.frames()))

    # -------------------------------------------------------------- sidecars

    def has(self, name: str) -> bool:
        return name in self.sidecars

    def depth(self) -> np.ndarray | None:
        """``(T, H, W)`` metres (0 = no depth) from a single-stream sidecar, else ``None``."""
        if "depth.npz" in self.sidecars:
            d = _npz(self.sidecars["depth.npz"], "depth")
            return self._check_frames(np.asarray(d, np.float64), "depth.npz", image=True)
        if "depth" not in self.sidecars or "depth_chunks" in self.sidecars:
            return None
        files = _images(self.sidecars["depth"])
        return self._check_frames(_read_depth_pngs(files), "depth/", image=True)

    def depth_chunks(self) -> list[tuple[int, np.ndarray]] | None:
        """Overlapping depth chunks ``[(start, (L, H, W) metres), ...]``, else ``None``."""
        if "depth_chunks" not in self.sidecars:
            return None
        meta = self.sidecars["depth_chunks"]
        try:
            chunks = json.loads(meta.read_text())["chunks"]
        except (OSError, ValueError, KeyError) as exc:
            raise DemoError(f"{meta}: not a chunk list ({exc})") from exc
        out = []
        for c in chunks:
            files = _images(meta.parent / c["dir"], self.path)
            d = _read_depth_pngs(files)
            if len(d) != c["stop"] - c["start"] or c["stop"] > self.num_frames:
                raise DemoError(
                    f"{meta}: chunk {c['dir']} has {len(d)} frames, expected "
                    f"{c['stop'] - c['start']} within {self.num_frames}"
                )
            out.append((int(c["start"]), self._check_frames(d, c["dir"], image=True, n=len(d))))
        return out

    def masks(self, kind: str = "masks") -> np.ndarray | None:
        """``(T', H, W)`` bool object (or ``"hand_masks"``) masks; ``T'`` is 1 when only the first
        frame's is given, else the number of frames."""
        if kind not in self.sidecars:
            return None
        import cv2

        files = _images(self.sidecars[kind])
        ms = []
        for f in files:
            m = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            if m is None:
                raise DemoError(f"{f}: unreadable mask")
            if m.shape != (self.height, self.width):
                raise DemoError(
                    f"{f}: the mask is {m.shape}, frames are {(self.height, self.width)}"
                )
            ms.append(m > 0)
        arr = np.stack(ms)
        if len(arr) not in (1, self.num_frames):
            raise DemoError(
                f"{self.sidecars[kind]}: {len(arr)} masks for {self.num_frames} "
                "frames (give one per frame, or only the first)"
            )
        if arr.shape[1:] != (self.height, self.width):
            raise DemoError(
                f"{self.sidecars[kind]}: masks are {arr.shape[1:]}, frames are "
                f"{(self.height, self.width)}"
            )
        return arr

    def first_box(self) -> tuple[int, int, int, int] | None:
        """The object's box ``(x0, y0, x1, y1)`` pixels in the first frame, else ``None``."""
        if "box.json" not in self.sidecars:
            return None
        p = self.sidecars["box.json"]
        try:
            x0, y0, x1, y1 = (round(float(v)) for v in json.loads(p.read_text())["box"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise DemoError(f'{p}: needs {{"box": [x0, y0, x1, y1]}} ({exc})') from exc
        if not (0 <= x0 < x1 <= self.width and 0 <= y0 < y1 <= self.height):
            raise DemoError(
                f"{p}: box {[x0, y0, x1, y1]} is not inside the {self.width}×{self.height} frame"
            )
        return x0, y0, x1, y1

    def mesh(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The object mesh ``(vertices (V, 3), faces (F, 3))``, else ``None``."""
        if "mesh" not in self.sidecars:
            return None
        return load_mesh(self.sidecars["mesh"])

    def hands(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(keypoints (T, 2, 21, 3), valid (T, 2))`` camera frame, else ``None``."""
        if "hands.npz" not in self.sidecars:
            return None
        p = self.sidecars["hands.npz"]
        kp = np.asarray(_npz(p, "keypoints"), np.float64)
        if kp.ndim != 4 or kp.shape[1:] != (2, 21, 3):
            raise DemoError(f"{p}: keypoints must be (T, 2, 21, 3), got {kp.shape}")
        kp = self._check_frames(kp, "hands.npz")
        with np.load(p) as z:
            valid = np.asarray(z["valid"], bool) if "valid" in z else np.isfinite(kp).all((2, 3))
        if valid.shape != kp.shape[:2]:
            raise DemoError(f"{p}: valid must be (T, 2), got {valid.shape}")
        return kp, valid & np.isfinite(kp).all((2, 3))

    def poses(self) -> np.ndarray | None:
        if "poses.npz" not in self.sidecars:
            return None
        P = np.asarray(_npz(self.sidecars["poses.npz"], "poses"), np.float64)
        if P.ndim != 3 or P.shape[1:] != (4, 4):
            raise DemoError(f"{self.sidecars['poses.npz']}: poses must be (T, 4, 4)")
        return self._check_frames(P, "poses.npz")

    def body(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(hips (T, 2, 3), pelvis (T, 3))`` camera frame, else ``None``."""
        if "body.npz" not in self.sidecars:
            return None
        p = self.sidecars["body.npz"]
        hips = self._check_frames(np.asarray(_npz(p, "hips"), np.float64), "body.npz")
        pelvis = self._check_frames(np.asarray(_npz(p, "pelvis"), np.float64), "body.npz")
        if hips.shape[1:] != (2, 3) or pelvis.shape[1:] != (3,):
            raise DemoError(f"{p}: hips must be (T, 2, 3) and pelvis (T, 3)")
        return hips, pelvis

    def _check_frames(self, a: np.ndarray, what: str, *, image=False, n=None) -> np.ndarray:
        n = self.num_frames if n is None else n
        if len(a) != n:
            raise DemoError(f"{self.path / what}: {len(a)} frames, the video has {n}")
        if image and a.shape[1:3] != (self.height, self.width):
            raise DemoError(
                f"{self.path / what}: images are {a.shape[1:3]}, frames are "
                f"{(self.height, self.width)}"
            )
        return a


@dataclass
class MocapDemo:
    """A motion-capture demo: hands and object already in the simulator frame."""

    path: Path
    name: str
    hands: np.ndarray
    """``(T, 2, 21, 3)`` simulator frame, NaN where missing."""
    vertices: np.ndarray
    faces: np.ndarray
    object_poses: np.ndarray
    """``(T, 4, 4)`` object-to-simulator."""
    fps: float
    table_height: float | None
    task: str | None = None
    """The task in words, when the file gives one."""

    @property
    def num_frames(self) -> int:
        return len(self.hands)


def _npz(path: Path, key: str):
    try:
        with np.load(path) as z:
            if key not in z:
                raise DemoError(f"{path}: no array {key!r} (has {sorted(z.files)})")
            return z[key]
    except DemoError:
        raise
    except Exception as exc:
        raise DemoError(f"{path}: not a readable npz ({exc})") from exc


def inside(root: Path, path: Path) -> Path:
    """``path``, unless it resolves (its links followed) outside the folder ``root``: a demo's
    files are read only from inside its folder. Raises :class:`DemoError` naming both."""
    target = Path(path).resolve()
    if not target.is_relative_to(Path(root).resolve()):
        raise DemoError(f"{path}: leaves the demo folder {root} (it resolves to {target})")
    return Path(path)


def _images(folder: Path, root: Path | None = None) -> list[Path]:
    """The image files of ``folder``, sorted by name, each inside ``root`` (default: the
    folder's parent, the demo folder)."""
    root = folder.parent if root is None else root
    inside(root, folder)
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS)
    if not files:
        raise DemoError(f"{folder}: no images")
    return [inside(root, f) for f in files]


def _read_depth_pngs(files: list[Path]) -> np.ndarray:
    import cv2

    out = []
    for f in files:
        d = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if d is None or d.ndim != 2:
            raise DemoError(f"{f}: not a single-channel depth image")
        if out and d.shape != out[0].shape:
            raise DemoError(f"{f}: the depth image is {d.shape}, the first is {out[0].shape}")
        out.append(d.astype(np.float64) / 1000.0)
    return np.stack(out)


def load_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:
        raise DemoError(f"{path}: unreadable mesh ({exc})") from exc
    return check_mesh(mesh.vertices, mesh.faces, path)


def check_mesh(vertices, faces, where) -> tuple[np.ndarray, np.ndarray]:
    """``vertices (V, 3)`` float64 and ``faces (F, 3)`` int64 of a demo's object mesh, or a
    :class:`DemoError` naming ``where``: 4+ finite vertices, 1+ triangles indexing them."""
    v, f = np.asarray(vertices, np.float64), np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or not np.isfinite(v).all():
        raise DemoError(f"{where}: the mesh needs 4+ finite vertices (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.dtype.kind not in "iu":
        raise DemoError(f"{where}: the mesh needs 1+ integer triangle faces (F, 3), got "
                        f"{f.shape} {f.dtype}")  # fmt: skip
    if f.min() < 0 or f.max() >= len(v):
        raise DemoError(f"{where}: the mesh's faces index vertices outside 0..{len(v) - 1}")
    return v, f.astype(np.int64)


def _video_info(path: Path) -> tuple[int, int, int, float]:
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise DemoError(f"{path}: not a readable video")
        ok, img = cap.read()
        if not ok or img is None:
            raise DemoError(f"{path}: the video has no readable frame")
        fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        # Containers may claim more frames than they hold: count what decodes.
        count = 1
        while cap.grab():
            count += 1
        return min(count, n) if n > 0 else count, img.shape[0], img.shape[1], float(fps)
    finally:
        cap.release()


def _intrinsics(path: Path | None, h: int, w: int) -> tuple[np.ndarray, bool, float | None]:
    if path is None:
        f = w / 2 / math.tan(DEFAULT_FOV / 2)
        return np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]]), False, None
    try:
        d = json.loads(path.read_text())
        if "K" in d:
            K = np.asarray(d["K"], np.float64)
        else:
            K = np.array([[d["fx"], 0, d["cx"]], [0, d["fy"], d["cy"]], [0, 0, 1.0]], float)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DemoError(f"{path}: intrinsics need K (3×3) or fx, fy, cx, cy ({exc})") from exc
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DemoError(f"{path}: K must be a finite 3×3 with positive focal lengths")
    fps = d.get("fps")
    if fps is not None:
        try:
            fps = float(fps)
        except (TypeError, ValueError):
            fps = math.nan
        if not math.isfinite(fps) or fps <= 0:
            raise DemoError(f"{path}: fps must be a positive number, got {d['fps']!r}")
    return K, True, fps


def load_demo(path: str | Path) -> Demo | MocapDemo:
    """Reads a demo folder, a bare video file or a mocap ``.npz`` (see the module docstring).

    Raises:
        DemoError: unreadable or truncated video, no frames, bad sidecar shapes or lengths;
            the message names the file (and the frame where one is at fault).
    """
    p = Path(path)
    if not p.exists():
        raise DemoError(f"{p}: no such file or folder")
    if p.is_file() and p.suffix.lower() == ".npz":
        return _load_mocap(p)
    if p.is_file():
        if p.suffix.lower() not in VIDEO_EXTENSIONS:
            raise DemoError(f"{p}: not a video ({', '.join(VIDEO_EXTENSIONS)}) or mocap .npz")
        n, h, w, fps = _video_info(p)
        K, given, _ = _intrinsics(None, h, w)
        return Demo(p, p.stem, p, [], n, h, w, fps, K, given)
    videos = sorted(q for q in p.iterdir() if q.suffix.lower() in VIDEO_EXTENSIONS)
    frames_dir = p / "frames"
    if frames_dir.is_dir():
        files = _images(frames_dir, p)
        import cv2

        first = cv2.imread(str(files[0]))
        if first is None:
            raise DemoError(f"{files[0]}: unreadable image (frame 0)")
        n, (h, w), video, fps = len(files), first.shape[:2], None, 30.0
    elif videos:
        if len(videos) > 1:
            raise DemoError(f"{p}: several videos {[v.name for v in videos]}; one per demo")
        files, video = [], inside(p, videos[0])
        n, h, w, fps = _video_info(video)
    else:
        raise DemoError(f"{p}: no video file and no frames/ folder")
    intr = p / "intrinsics.json"
    K, given, fps_json = _intrinsics(inside(p, intr) if intr.exists() else None, h, w)
    fps = float(fps_json or fps)
    sidecars: dict[str, Path] = {}
    for name in ("hands.npz", "poses.npz", "body.npz", "depth.npz", "box.json"):
        if (p / name).is_file():
            sidecars[name] = p / name
    for name in ("depth", "masks", "hand_masks"):
        if (p / name).is_dir():
            sidecars[name] = p / name
    if (p / "depth" / "chunks.json").is_file():
        sidecars["depth_chunks"] = p / "depth" / "chunks.json"
    meshes = sorted(
        q for q in p.iterdir() if q.stem == "object" and q.suffix.lower() in MESH_EXTENSIONS
    )
    if meshes:
        sidecars["mesh"] = meshes[0]
    if (p / "task.txt").exists():
        sidecars["task.txt"] = p / "task.txt"
    for q in sidecars.values():  # a folder's own entries too; depth chunks' where read
        for f in [q, *(q.iterdir() if q.is_dir() else ())]:
            inside(p, f)
    return Demo(p, p.name, video, files, n, h, w, fps, K, given, sidecars)


def _load_mocap(p: Path) -> MocapDemo:
    try:
        z = dict(np.load(p))
    except Exception as exc:
        raise DemoError(f"{p}: not a readable npz ({exc})") from exc
    missing = [
        k for k in ("hands", "object_vertices", "object_faces", "object_poses") if k not in z
    ]
    if missing:
        raise DemoError(f"{p}: a mocap file needs {missing} (has {sorted(z)})")
    hands = np.asarray(z["hands"], np.float64)
    poses = np.asarray(z["object_poses"], np.float64)
    if hands.ndim != 4 or hands.shape[1:] != (2, 21, 3):
        raise DemoError(f"{p}: hands must be (T, 2, 21, 3), got {hands.shape}")
    if poses.shape != (len(hands), 4, 4):
        raise DemoError(f"{p}: object_poses must be ({len(hands)}, 4, 4), got {poses.shape}")
    if not np.isfinite(poses).all() or np.isinf(hands).any():
        raise DemoError(f"{p}: object_poses must be finite and hands free of inf")
    fps = float(z.get("fps", 30.0))
    if not fps > 0:
        raise InvalidInputError(f"{p}: fps must be positive, got {fps}")
    th = float(z["table_height"]) if "table_height" in z else None
    v, f = check_mesh(z["object_vertices"], z["object_faces"], p)
    task = str(z["task"]).strip() if "task" in z and np.ndim(z["task"]) == 0 else ""
    return MocapDemo(p, p.stem, hands, v, f, poses, fps, th, task or None)
