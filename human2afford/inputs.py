"""List the clips under ``--videos`` (a local directory or ``s3://bucket/prefix``)."""
from __future__ import annotations

import os

import pyarrow.fs as pafs

from human2afford.storage import Storage, is_s3, local_path_escapes
from schemas import ClipRef
from stages.ingest import CLIP_EXTENSIONS


def _is_clip(name: str) -> bool:
    return not name.startswith(".") and name.lower().endswith(CLIP_EXTENSIONS)


def _printable(path: str) -> tuple[str, str | None]:
    """A valid-UTF-8 version of ``path`` and, if the original is not valid UTF-8, why it is refused."""
    try:
        path.encode("utf-8")
        return path, None
    except UnicodeEncodeError:
        shown = os.fsencode(path).decode("utf-8", errors="backslashreplace")
        return shown, "file name is not valid UTF-8; rename the file"


def list_clips(videos: str, storage: Storage) -> list[ClipRef]:
    """Every clip file, sorted by URI. Files that must not be read carry a ``listing_issue``."""
    if is_s3(videos):
        return _list_s3(videos.rstrip("/"), storage)
    return _list_local(os.path.abspath(videos))


def _list_local(root: str) -> list[ClipRef]:
    if not os.path.isdir(root):
        raise FileNotFoundError(f"--videos {root}: no such directory")
    refs = []
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in sorted(filenames):
            if not _is_clip(name):
                continue
            path = os.path.join(dirpath, name)
            shown, issue = _printable(path)
            if issue is None and os.path.islink(path) and local_path_escapes(root, path):
                issue = "symlink leaves the input root; not followed"
            try:
                st = os.lstat(path) if issue else os.stat(path)
                size, mtime = st.st_size, st.st_mtime_ns
            except OSError as e:
                size, mtime, issue = 0, 0, issue or f"cannot stat file ({e.strerror})"
            refs.append(ClipRef(clip_uri=shown, input_root=root, size=size, mtime_ns=mtime, listing_issue=issue))
    return sorted(refs, key=lambda r: r.clip_uri)


def _list_s3(root: str, storage: Storage) -> list[ClipRef]:
    fs, path = storage.fs(root)
    infos = fs.get_file_info(pafs.FileSelector(path, recursive=True, allow_not_found=True))
    refs = []
    for info in infos:
        if info.type == pafs.FileType.File and _is_clip(info.base_name):
            mtime = int(info.mtime.timestamp() * 1e9) if info.mtime else 0
            refs.append(ClipRef(clip_uri="s3://" + info.path, input_root=root, size=info.size or 0, mtime_ns=mtime))
    return sorted(refs, key=lambda r: r.clip_uri)
