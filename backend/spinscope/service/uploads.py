"""Unpacking uploaded zips without letting them escape, lie or overfill."""

from __future__ import annotations

import shutil
import zipfile
import zlib
from pathlib import Path

from fastapi import HTTPException, Request


async def receive(request: Request, dest: Path, limit_mb: int) -> int:
    """Stream a request's body into ``dest``, refusing it (413) as soon as it
    passes ``limit_mb``: the body is never held in memory. Returns its size."""
    limit = limit_mb * 1024 * 1024
    size = 0
    with dest.open("wb") as fh:
        async for chunk in request.stream():
            size += len(chunk)
            if size > limit:
                raise HTTPException(413, f"upload larger than {limit_mb} MB (max_upload_mb)")
            fh.write(chunk)
    return size


def safe_extract(zpath: Path, dest: Path, max_bytes: int) -> Path:
    """Extract a capture zip; returns the folder holding capture.json."""
    safe_extract_dir(zpath, dest, max_bytes)
    if (dest / "capture.json").is_file():
        return dest
    subs = [p for p in dest.iterdir() if p.is_dir() and (p / "capture.json").is_file()]
    if len(subs) == 1:
        return subs[0]
    raise HTTPException(400, "the zip holds no capture.json (at its root or in one folder): "
                             "zip the capture folder itself")


def safe_extract_dir(zpath: Path, dest: Path, max_bytes: int) -> Path:
    """Extract a zip, refusing anything that could escape ``dest``."""
    try:
        zf = zipfile.ZipFile(zpath)
    except zipfile.BadZipFile as exc:
        raise HTTPException(400, "the upload is not a zip file") from exc
    with zf:
        total = 0
        for info in zf.infolist():
            name = info.filename
            parts = Path(name).parts
            if name.startswith(("/", "\\")) or ".." in parts or (parts and ":" in parts[0]):
                raise HTTPException(400, f"zip entry {name!r} points outside the capture; "
                                         f"nothing was written")
            if (info.external_attr >> 16) & 0o170000 == 0o120000:
                raise HTTPException(400, f"zip entry {name!r} is a symbolic link; not accepted")
            total += info.file_size
            if total > max_bytes:
                raise HTTPException(413, "the zip unpacks to more than the upload limit allows")
        dest.mkdir(parents=True)
        try:
            zf.extractall(dest)
        except (zipfile.BadZipFile, zlib.error, EOFError, ValueError,
                NotImplementedError) as exc:
            shutil.rmtree(dest, ignore_errors=True)
            raise HTTPException(400, f"the zip is damaged ({exc}); nothing was kept") from exc
    return dest
