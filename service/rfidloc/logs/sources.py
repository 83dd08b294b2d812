"""A LOG on disk as a list of files in memory: one file, a folder, or a tar archive.

Archives (``.tar.xz``, ``.tar.gz``, ``.tar``, ...) are read with :mod:`tarfile` into memory,
member by member; nothing is extracted to disk. Every file is named ``{group}/{file}``: the
archive's top folder (or the archive's name without its extensions), the folder's name, or a
single file's parent folder, then its path inside; truth files match experiments and
positions by these names. Files are listed in natural name order (``2.csv`` before
``10.csv``).
"""

from __future__ import annotations

import tarfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from rfidloc.logs.model import LogError, natural_key

ARCHIVE_SUFFIXES = (".tar.xz", ".txz", ".tar.gz", ".tgz", ".tar.bz2", ".tbz2", ".tar")
TRUTH_FILE = "truth.json"
"""A folder's ground truth, never read as log data."""


@dataclass(frozen=True)
class SourceFile:
    """One file of a LOG, read into memory."""

    name: str
    """``{group}/{path inside the group}``."""
    data: bytes

    @property
    def group(self) -> str:
        """The archive's or folder's name (the experiment)."""
        return self.name.split("/", 1)[0]

    @property
    def filename(self) -> str:
        """The file's own name, without folders."""
        return PurePosixPath(self.name).name

    @property
    def suffix(self) -> str:
        """Lower-case extension, with the dot."""
        return PurePosixPath(self.name).suffix.lower()


def is_archive(path: Path) -> bool:
    """Whether ``path`` names a tar archive by its extension."""
    return path.name.lower().endswith(ARCHIVE_SUFFIXES)


def log_name(path: Path) -> str:
    """The name of a LOG for reports: an archive's name without its extensions."""
    name = path.name
    for suffix in ARCHIVE_SUFFIXES:
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return path.stem if path.is_file() else name


def open_log(path: str | Path) -> list[SourceFile]:
    """Every file of the LOG at ``path`` (``truth.json`` excepted), in natural name order."""
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file or folder")
    if path.is_dir():
        files = [
            SourceFile(f"{path.name}/{p.relative_to(path).as_posix()}", p.read_bytes())
            for p in path.rglob("*")
            if p.is_file() and p.name != TRUTH_FILE
        ]
    elif is_archive(path):
        files = _archive_files(path)
    else:
        group = path.resolve().parent.name or "log"
        files = [SourceFile(f"{group}/{path.name}", path.read_bytes())]
    return sorted(files, key=lambda f: natural_key(f.name))


def _archive_files(path: Path) -> list[SourceFile]:
    """The regular files of a tar archive, read in memory (links and devices are skipped)."""
    group = log_name(path)
    out: list[SourceFile] = []
    try:
        with tarfile.open(path, mode="r:*") as tar:
            for member in tar:
                if not member.isfile():
                    continue
                parts = [p for p in PurePosixPath(member.name).parts if p not in ("", ".", "..")]
                if not parts or parts[-1] == TRUTH_FILE:
                    continue
                if len(parts) == 1:  # a flat archive: its own name is the group
                    parts = [group, *parts]
                handle = tar.extractfile(member)
                if handle is not None:
                    out.append(SourceFile("/".join(parts), handle.read()))
    except (tarfile.TarError, EOFError, OSError) as exc:
        raise LogError(f"{path}: not a readable tar archive ({exc})") from None
    return out
