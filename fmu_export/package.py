"""Writing an FMU archive: the output file appears complete or not at all (a hidden ``.part`` file
beside it, renamed at the end; on failure it and the folders created for it are removed), and the
build tree lives in a temporary folder or in a new/empty ``build_dir`` that is never cleared."""
from __future__ import annotations

import contextlib
import os
import uuid
import zipfile
from pathlib import Path

from .errors import ExportError

__all__ = ["replacing", "build_root", "write_archive", "check_out_path"]


def build_root(build_dir: str | os.PathLike) -> Path:
    """build_dir made ready for a build tree: created, or existing and empty (never cleared)."""
    root = Path(build_dir).absolute()
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise ExportError(f"build_dir {str(root)!r}: exists and is not an empty directory "
                         "(the build tree is kept there: give a new or empty directory)")
    root.mkdir(parents=True, exist_ok=True)
    return root


def _missing_parents(path: Path) -> list[Path]:
    """The ancestors of path that do not exist yet, deepest first (removed again on failure)."""
    return [d for d in path.absolute().parents if not d.exists()]


def check_out_path(out_path: Path) -> None:
    """Refuse an output path that names a directory (before any work is done)."""
    if Path(out_path).is_dir():
        raise ExportError(f"{str(out_path)!r} is a directory, not a file name")


def _reserve_output(out_path: Path) -> Path:
    """Check the output path and create the (unique) .part file the archive is written to."""
    check_out_path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    part = out_path.with_name(f".{out_path.name[:100]}.{os.getpid()}.{uuid.uuid4().hex[:8]}.part")
    os.close(os.open(part, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))     # the umask applies, as for open()
    return part


@contextlib.contextmanager
def replacing(out_path: str | os.PathLike):
    """Yield a unique hidden .part path beside out_path, renamed to out_path at the end; on any
    failure the .part file and the parent folders created for it are removed."""
    out_path = Path(out_path)
    new_dirs = _missing_parents(out_path)
    part = None
    try:
        part = _reserve_output(out_path)
        yield part
        os.replace(part, out_path)
    except BaseException:
        if part is not None:
            part.unlink(missing_ok=True)
        for d in new_dirs:            # deepest first; only the ones created here
            try:
                d.rmdir()
            except OSError:
                break
        raise




#: the time stamp of every archive member (the zip epoch): an FMU's bytes depend on its content only
ZIP_DATE_TIME = (1980, 1, 1, 0, 0, 0)


def write_archive(archive: Path, tree: Path, libs: dict[str, Path]) -> None:
    """Zip the FMU: modelDescription.xml, each binary under binaries/<platform>/, and sources/ --
    reproducibly: members sorted by name, fixed time stamps and permissions."""
    members = {"modelDescription.xml": (tree / "modelDescription.xml", 0o644),
               **{f"binaries/{plat}/{lib.name}": (lib, 0o755) for plat, lib in libs.items()}}
    members.update({f"sources/{f.name}": (f, 0o644) for f in (tree / "sources").iterdir()})
    with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(members):
            path, mode = members[name]
            info = zipfile.ZipInfo(name, ZIP_DATE_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.create_system = 3                   # unix: the mode below is what unzip restores
            info.external_attr = (0o100000 | mode) << 16
            zf.writestr(info, path.read_bytes())
