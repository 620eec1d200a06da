"""Finding the demos under a folder, and what identifies one: a stable name and a content
digest."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dexman.errors import DemoError

__all__ = ["demo_digest", "demo_id", "find_demos"]

VIDEO_EXTENSIONS = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v")


def find_demos(root: str | Path) -> list[Path]:
    """Every demo under ``root``: folders holding a video or ``frames/``, bare videos and mocap
    ``.npz`` files (not sidecars inside demo folders), sorted."""
    root = Path(root)
    if not root.is_dir():
        raise DemoError(f"{root}: not a folder")
    out: list[Path] = []

    def visit(d: Path) -> None:
        entries = sorted(d.iterdir())
        if (d / "frames").is_dir() or any(q.suffix.lower() in VIDEO_EXTENSIONS for q in entries):
            if d != root or (d / "frames").is_dir():
                out.append(d)
                return
        for q in entries:
            if q.is_dir():
                visit(q)
            elif q.suffix.lower() in VIDEO_EXTENSIONS or (
                q.suffix.lower() == ".npz" and _is_mocap(q)
            ):
                out.append(q)

    visit(root)
    return out


def demo_id(path: str | Path, root: str | Path) -> str:
    """A stable name for a demo found under ``root``: its path below it with ``/`` as ``__``
    (a file without its suffix)."""
    path, root = Path(path), Path(root)
    rel = path.relative_to(root) if path != root else Path(path.name)
    return "__".join(rel.with_suffix("").parts) if path.is_file() else "__".join(rel.parts)


def demo_digest(path: str | Path) -> str:
    """A SHA-256 hex digest of a demo's content: of a file's bytes, or of a folder's files
    (their paths below it, sizes and bytes; hidden files left out). A renamed or moved copy
    has the same digest; a changed file gives another."""
    import hashlib

    path = Path(path)
    h = hashlib.sha256()
    if path.is_dir():
        files = sorted(
            q for q in path.rglob("*")
            if q.is_file() and not any(part.startswith(".") for part in q.relative_to(path).parts)
        )  # fmt: skip
    else:
        files = [path]
    try:
        for q in files:
            rel = q.relative_to(path).as_posix() if q != path else ""
            h.update(f"{rel}\0{q.stat().st_size}\0".encode())
            with open(q, "rb") as f:
                while block := f.read(1 << 20):
                    h.update(block)
    except OSError as exc:
        raise DemoError(f"{path}: cannot read the demo ({exc})") from exc
    return h.hexdigest()


def _is_mocap(p: Path) -> bool:
    try:
        with np.load(p) as z:
            return "hands" in z and "object_poses" in z
    except Exception:
        return False
