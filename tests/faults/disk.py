"""Small disks that fill up, for the fault tests: a real size-limited tmpfs (needs permission to mount) and a
simulated one that always works (every write under a directory is metered and fails with ENOSPC past a budget).

Both are filled to leave a given number of bytes free, and freed again, like a disk a lab's other jobs fill.
"""

from __future__ import annotations

import builtins
import errno
import io
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

# "<root>:<bytes>": a simulated disk for a subprocess (see install_from_env).
BUDGET_ENV = "ROSA_TEST_DISK_BUDGET"
_BALLAST = ".ballast"


class TmpfsDisk:
    """A tmpfs of ``size`` bytes mounted at ``root``; :meth:`fill` leaves ``free`` bytes with a ballast file."""

    kind = "tmpfs"

    def __init__(self, root: Path, size: int) -> None:
        self.root = root
        root.mkdir(parents=True, exist_ok=True)
        r = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size // 1024}k", "tmpfs", str(root)],
            capture_output=True,
            text=True,
        )
        if r.returncode != 0:
            raise PermissionError(r.stderr.strip() or f"mount exited {r.returncode}")

    def env(self) -> dict[str, str]:
        return {}

    def fill(self, free: int) -> None:
        st = os.statvfs(self.root)
        ballast = st.f_bavail * st.f_frsize - free
        assert ballast >= 0, f"only {st.f_bavail * st.f_frsize} bytes are free, asked to leave {free}"
        with open(self.root / _BALLAST, "wb") as f:
            f.truncate(0)
            for _ in range(ballast // (1 << 20)):
                f.write(b"\0" * (1 << 20))
            f.write(b"\0" * (ballast % (1 << 20)))

    def free(self) -> None:
        (self.root / _BALLAST).unlink(missing_ok=True)

    def close(self) -> None:
        if subprocess.run(["umount", str(self.root)], capture_output=True).returncode != 0:
            # Busy: this process may still map a dataset's Arrow file from it. Detached now, freed once unused.
            subprocess.run(["umount", "--lazy", str(self.root)], capture_output=True)


class SimulatedDisk:
    """Every write to a file under ``root`` is metered: past the budget set by :meth:`fill`, a write writes what
    still fits and the next one fails with ENOSPC, as on a real disk. Deletions give nothing back (a stricter disk);
    :meth:`free` lifts the limit. Installed in this process (:meth:`install`) or a subprocess (:meth:`env`)."""

    kind = "simulated"

    def __init__(self, root: Path) -> None:
        self.root = root
        root.mkdir(parents=True, exist_ok=True)
        self.left: int | None = None
        self._undo: list[tuple[Any, str, Any]] = []

    def env(self) -> dict[str, str]:
        return {BUDGET_ENV: f"{self.root}:{self.left}"} if self.left is not None else {}

    def fill(self, free: int) -> None:
        self.left = free

    def free(self) -> None:
        self.left = None

    def covers(self, file: Any, mode: str) -> bool:
        if self.left is None or not any(c in mode for c in "wax+"):
            return False
        if isinstance(file, int):
            try:  # rosa.atomic writes through os.fdopen of a mkstemp descriptor
                file = os.readlink(f"/proc/self/fd/{file}")
            except OSError:
                return False
        try:
            return Path(os.path.abspath(os.fspath(file))).is_relative_to(self.root)
        except TypeError:
            return False

    def install(self) -> None:
        # accelerate and transformers keep their own reference to safetensors' save_file: imported, so it is patched.
        import accelerate.utils.other  # noqa: F401
        import safetensors.torch
        import torch
        import transformers.modeling_utils  # noqa: F401

        real_open, real_save, real_save_file = io.open, torch.save, safetensors.torch.save_file
        disk = self

        def metered_open(file, mode="r", buffering=-1, encoding=None, errors=None, newline=None, closefd=True, opener=None):  # fmt: skip
            if not disk.covers(file, mode):
                return real_open(file, mode, buffering, encoding, errors, newline, closefd, opener)
            raw = _Metered(real_open(file, mode.replace("t", "").replace("b", "") + "b", 0, None, None, None, closefd, opener), disk)  # fmt: skip
            if "b" in mode and buffering == 0:
                return raw
            buffered = io.BufferedRandom(raw) if "+" in mode else io.BufferedWriter(raw)
            if "b" in mode:
                return buffered
            lines = buffering == 1
            return io.TextIOWrapper(buffered, encoding or "utf-8", errors, newline, line_buffering=lines)

        def metered_save(obj, f, *args, **kwargs):
            if isinstance(f, (str, os.PathLike)) and disk.covers(f, "wb"):
                with metered_open(f, "wb") as fh:
                    return real_save(obj, fh, *args, **kwargs)
            return real_save(obj, f, *args, **kwargs)

        def metered_save_file(tensors, filename, metadata=None):
            if not disk.covers(filename, "wb"):
                return real_save_file(tensors, filename, metadata)
            with metered_open(filename, "wb") as fh:
                fh.write(safetensors.torch.save(tensors, metadata=metadata))

        self._patch(builtins, "open", metered_open)
        self._patch(io, "open", metered_open)
        for real, fake in ((real_save, metered_save), (real_save_file, metered_save_file)):
            for mod in list(sys.modules.values()):
                for name, value in list(getattr(mod, "__dict__", {}).items()):
                    if value is real:
                        self._patch(mod, name, fake)

    def _patch(self, owner: Any, name: str, value: Any) -> None:
        self._undo.append((owner, name, getattr(owner, name)))
        setattr(owner, name, value)

    def close(self) -> None:
        while self._undo:
            owner, name, value = self._undo.pop()
            setattr(owner, name, value)


class _Metered(io.RawIOBase):
    """A raw file whose writes draw on the disk's budget: a short write once it runs low, then ENOSPC."""

    def __init__(self, raw: io.FileIO, disk: SimulatedDisk) -> None:
        self._raw, self._disk = raw, disk
        self.name, self.mode = raw.name, raw.mode

    def write(self, b) -> int:
        left = self._disk.left
        data = memoryview(b).cast("B")
        if left is not None and left <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = self._raw.write(data if left is None else data[:left])
        if self._disk.left is not None:
            self._disk.left -= n
        return n

    def readinto(self, b) -> int:
        return self._raw.readinto(b)

    def readable(self) -> bool:
        return self._raw.readable()

    def writable(self) -> bool:
        return self._raw.writable()

    def seekable(self) -> bool:
        return self._raw.seekable()

    def seek(self, pos: int, whence: int = 0) -> int:
        return self._raw.seek(pos, whence)

    def tell(self) -> int:
        return self._raw.tell()

    def truncate(self, size: int | None = None) -> int:
        return self._raw.truncate(size)

    def fileno(self) -> int:
        return self._raw.fileno()

    def close(self) -> None:
        if not self.closed:
            self._raw.close()
        super().close()


def install_from_env() -> None:
    """In a subprocess: meter the writes under the directory that ``ROSA_TEST_DISK_BUDGET`` names."""
    spec = os.environ.pop(BUDGET_ENV, "")
    if spec:
        root, _, left = spec.rpartition(":")
        disk = SimulatedDisk(Path(root))
        disk.fill(int(left))
        disk.install()


def tree_bytes(root: Path) -> int:
    """What the files under ``root`` take on a disk of 4 KiB blocks."""
    return sum(-(-p.stat().st_size // 4096) * 4096 for p in root.rglob("*") if p.is_file())


def leftovers(root: Path) -> list[str]:
    """Temp copies of rosa.atomic's writes under ``root`` (none may survive a failed write)."""
    return sorted(str(p.relative_to(root)) for p in root.rglob(".*.tmp"))


def copy_tree(src: Path, dst: Path) -> None:
    shutil.copytree(src, dst, symlinks=True)
