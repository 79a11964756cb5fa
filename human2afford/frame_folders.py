"""Folders of numbered frames as clips (EPIC-KITCHENS' ``rgb_frames/P01_01/frame_0000000001.jpg``).

The rule (conventions, "Input"; README, "Frame folders"):

- A folder is a *frame folder*, one clip, when at least two of its visible files (names not
  starting with ``.``) are images (``.jpg``, ``.jpeg``, ``.png``, any case) with a number in their
  name, and none is a video or ``.mcap`` clip (those stay clips of their own). Its subfolders are
  not searched for other clips; its other files (a ``.txt``, a ``.json``) are not part of it.
- Its URI is the folder's with a trailing ``/`` (``.../P01_01/``): a folder, never a file, so the
  video and MCAP readers never take it. Its sidecar is ``NAME.json`` beside the folder ``NAME/``.
- Its frames are its image files ordered by the *last* number in the name (``frame_9.jpg`` before
  ``frame_10.jpg``; ``P01_01_0000000042.jpg`` is 42). Frame index = position in that order: the
  lowest-numbered file is frame 0, whatever its number (EPIC-KITCHENS' ``frame_0000000001.jpg``
  is frame 0: its annotations' frame ``n`` is index ``n - 1``).
- Refused (a reject row at ingest, never a crash): an image without a number (``cover.jpg``), two
  images with the same number (``frame_7.jpg``, ``frame_07.png``), a gap in the numbering (a
  missing frame would shift the time of every later one, and the sidecar's frame indices with
  it), and for safety a frame that is a symlink leaving the input root, not a regular file, or
  named in something other than UTF-8.
- Size and mtime for resume: the sum of its image files' sizes and the newest mtime among them,
  so a changed, added or removed frame re-curates the clip.
"""
from __future__ import annotations

import os
import posixpath
import re
import stat
from dataclasses import dataclass
from typing import Iterable

import pyarrow.fs as pafs

from human2afford.storage import Storage, is_s3, local_path_escapes

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png")
MIN_FOLDER_FRAMES = 2  # numbered images that make a folder a clip; one picture is not a clip
_DIGITS = re.compile(r"\d+")


def is_image_name(name: str) -> bool:
    return not name.startswith(".") and name.lower().endswith(IMAGE_EXTENSIONS)


def frame_number(name: str) -> int | None:
    """The last run of digits in the name without its extension; None when there is none."""
    runs = _DIGITS.findall(name.rsplit(".", 1)[0])
    return int(runs[-1]) if runs else None


def is_frame_folder(names: Iterable[str], clip_extensions: tuple[str, ...]) -> bool:
    """Whether a folder holding the files ``names`` (base names) is one clip of frames."""
    numbered = 0
    for name in names:
        if name.startswith("."):
            continue
        low = name.lower()
        if low.endswith(clip_extensions):
            return False
        if low.endswith(IMAGE_EXTENSIONS) and frame_number(name) is not None:
            numbered += 1
    return numbered >= MIN_FOLDER_FRAMES


def folder_uri(path: str) -> str:
    """The clip URI of a frame folder: its path with one trailing ``/``."""
    return path.rstrip("/") + "/"


def is_folder_uri(uri: str) -> bool:
    return uri.endswith("/")


@dataclass(frozen=True)
class FrameFile:
    uri: str
    name: str
    size: int
    mtime_ns: int


@dataclass(frozen=True)
class FrameScan:
    """A frame folder's image files: in frame order when ``problem`` and ``unsafe`` are None.
    ``unsafe``: why nothing in it may be read; ``problem``: why its files are not a clip's frames."""

    files: tuple[FrameFile, ...]
    unsafe: str | None = None
    problem: str | None = None

    @property
    def size(self) -> int:
        return sum(f.size for f in self.files)

    @property
    def mtime_ns(self) -> int:
        return max((f.mtime_ns for f in self.files), default=0)

    @property
    def issue(self) -> str | None:
        return self.unsafe or self.problem


def scan_folder(storage: Storage, uri: str, input_root: str) -> FrameScan:
    """The image files of the frame folder ``uri`` (a local path or ``s3://``), checked and ordered."""
    folder = uri.rstrip("/")
    if is_s3(folder):
        fs, path = storage.fs(folder)
        infos = fs.get_file_info(pafs.FileSelector(path, recursive=False, allow_not_found=True))
        return scan_s3_files([i for i in infos if i.type == pafs.FileType.File])
    return scan_local(folder, input_root)


def scan_local(folder: str, input_root: str) -> FrameScan:
    """Local frame folder: each image file lstat-ed; symlinks followed only inside ``input_root``."""
    files, unsafe = [], None
    try:
        names = sorted(os.listdir(folder))
    except OSError as e:
        return FrameScan((), unsafe=f"cannot list the frame folder ({e.strerror})")
    for name in names:
        if not is_image_name(name):
            continue
        path = os.path.join(folder, name)
        try:
            name.encode("utf-8")
        except UnicodeEncodeError:
            shown = os.fsencode(name).decode("utf-8", errors="backslashreplace")
            unsafe = unsafe or f"frame file name {shown} is not valid UTF-8; rename the file"
            continue
        try:
            st = os.lstat(path)
            if stat.S_ISLNK(st.st_mode):
                if local_path_escapes(input_root, path):
                    unsafe = unsafe or f"frame {name} is a symlink that leaves the input root; not followed"
                    files.append(FrameFile(path, name, st.st_size, st.st_mtime_ns))
                    continue
                st = os.stat(path)
        except OSError as e:
            unsafe = unsafe or f"cannot stat frame {name} ({e.strerror})"
            continue
        if not stat.S_ISREG(st.st_mode):
            unsafe = unsafe or f"frame {name} is not a regular file; not read"
            continue
        files.append(FrameFile(path, name, st.st_size, st.st_mtime_ns))
    return _ordered(files, unsafe)


def scan_s3_files(infos: list[pafs.FileInfo]) -> FrameScan:
    """S3 frame folder from its listed objects (pyarrow ``FileInfo`` of the folder's own files)."""
    files = []
    for info in infos:
        if is_image_name(info.base_name):
            mtime = int(info.mtime.timestamp() * 1e9) if info.mtime else 0
            files.append(FrameFile("s3://" + info.path, info.base_name, info.size or 0, mtime))
    return _ordered(files, None)


def _ordered(files: list[FrameFile], unsafe: str | None) -> FrameScan:
    numbered, unnumbered = [], []
    for f in files:
        n = frame_number(f.name)
        (unnumbered if n is None else numbered).append((n, f))
    numbered.sort(key=lambda nf: (nf[0], nf[1].name))
    ordered = tuple(f for _, f in numbered) + tuple(f for _, f in sorted(unnumbered, key=lambda nf: nf[1].name))
    return FrameScan(ordered, unsafe, None if unsafe else _numbering_problem(numbered, unnumbered))


def _numbering_problem(numbered: list[tuple[int, FrameFile]], unnumbered: list[tuple[None, FrameFile]]) -> str | None:
    if unnumbered:
        names = sorted(f.name for _, f in unnumbered)
        more = f" (and {len(names) - 1} more)" if len(names) > 1 else ""
        return (f"image {names[0]}{more} in the frame folder has no frame number; every image in it must "
                f"be a numbered frame (frame_0000000001.jpg ...)")
    if len(numbered) < MIN_FOLDER_FRAMES:
        return f"the frame folder holds {len(numbered)} numbered image(s); at least {MIN_FOLDER_FRAMES} needed"
    for (a, fa), (b, fb) in zip(numbered, numbered[1:]):
        if a == b:
            return f"frame number {a} appears twice ({fa.name}, {fb.name})"
        if b != a + 1:
            missing = b - a - 1
            return (f"frame numbering has a gap: {missing} frame(s) missing between {fa.name} and {fb.name}; "
                    f"the frames of a folder must be numbered without gaps")
    return None


def clip_dir(uri: str) -> str:
    """The folder a clip lies in (where its sidecar is): of ``.../NAME/`` the folder holding NAME."""
    return posixpath.dirname(uri.rstrip("/"))
