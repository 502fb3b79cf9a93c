"""Files Sylva writes: names from stages checked before they become paths,
writes under a temporary name then renamed, temporaries of killed runs
removed, and memory checked before large allocations.

Temporaries are named `.<stem>.sylva-<host>-<pid>-<random><suffix>` beside
their final file. A later run removes, in each folder it writes, those of a
process of this host that no longer runs, and those of any host older than a
day (a farm's shared folders see other hosts' runs; a day outlives any write).
"""
from __future__ import annotations

import math
import os
import re
import socket
import time
from contextlib import contextmanager
from pathlib import Path

from sylva.errors import InputError

_HOST = re.sub(r"[^A-Za-z0-9_]", "_", socket.gethostname())[:40] or "host"
_TEMP = re.compile(r"^\..*\.sylva-(?P<host>[A-Za-z0-9_]+)-(?P<pid>\d+)-[a-z0-9]{8}(\.[^.]+)?$")
STALE_SECONDS = 86400.0
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
_CLEANED: set = set()


def check_name(name: str, where: str) -> str:
    """A name from a stage (an asset name, say) that will name files and
    folders: one path component of letters, digits, '_', '.', '-', not starting
    with '.' (so neither '..' nor a hidden file), at most 128 characters."""
    if not isinstance(name, str) or not _NAME.match(name) or len(name) > 128:
        raise InputError(f"{where}: {name!r} cannot name a file: use letters, digits, '_', '.' and '-', "
                         "not starting with '.' or containing '/'")
    return name


def temporary(path: Path) -> Path:
    """A fresh temporary name beside `path` (created empty, mode 0600)."""
    path = Path(path)
    clean_temporaries(path.parent)
    for _ in range(100):
        tag = os.urandom(5).hex()[:8]
        tmp = path.parent / f".{path.stem}.sylva-{_HOST}-{os.getpid()}-{tag}{path.suffix}"
        try:
            os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
            return tmp
        except FileExistsError:
            continue
    raise OSError(f"cannot make a temporary name beside {path}")


@contextmanager
def replacing(path: Path, mode: int = 0o644):
    """Yield a fresh temporary beside `path` to write; when the block ends
    without error it gets `mode` and is renamed to `path`, otherwise removed."""
    tmp = temporary(path)
    try:
        yield tmp
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path: Path, text: str) -> Path:
    """Write a text file under a temporary name, then rename."""
    with replacing(Path(path)) as tmp:
        tmp.write_text(text)
    return Path(path)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_temporaries(folder: Path, *, force: bool = False) -> list[Path]:
    """Remove the temporaries killed runs left in `folder` (not recursive);
    once per folder and process unless force. Returns what was removed."""
    folder = Path(folder)
    key = str(folder.resolve()) if folder.exists() else None
    if key is None or (key in _CLEANED and not force):
        return []
    _CLEANED.add(key)
    removed = []
    now = time.time()
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return []
    for entry in entries:
        m = _TEMP.match(entry.name)
        if not m or not entry.is_file(follow_symlinks=False):
            continue
        try:
            age = now - entry.stat(follow_symlinks=False).st_mtime
        except OSError:
            continue
        pid = int(m.group("pid"))
        dead = (m.group("host") == _HOST and pid != os.getpid() and not _alive(pid)) or age > STALE_SECONDS
        if dead:
            try:
                os.unlink(entry.path)
                removed.append(Path(entry.path))
            except OSError:
                pass
    return removed


def available_memory() -> int:
    """Bytes this process may still allocate: MemAvailable, within a cgroup limit if lower."""
    avail = None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
    except OSError:
        pass
    if avail is None:
        avail = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    for limit_file, usage_file in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                                   ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                                    "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            limit = Path(limit_file).read_text().strip()
            usage = int(Path(usage_file).read_text().strip())
        except (OSError, ValueError):
            continue
        if limit.isdigit() and int(limit) < 1 << 60:
            avail = min(avail, int(limit) - usage)
    return max(int(avail), 0)


def check_memory(nbytes: float, what: str) -> None:
    """An InputError naming `what` when it needs more memory than is available."""
    avail = available_memory()
    if not math.isfinite(nbytes) or nbytes > avail:
        raise InputError(f"{what}: needs about {nbytes / 2**30:.1f} GiB, more than the "
                         f"{avail / 2**30:.1f} GiB of memory available")
