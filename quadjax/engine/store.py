"""A sweep's output folder: manifest, atomic chunk parts, locking and provenance.

    OUT/manifest.json     study hash, trajectory count, chunk size
    OUT/study.yaml        the resolved study
    OUT/parts/chunk-NNNNNN.npz   one per finished chunk, written atomically
    OUT/timing-P.json     wall time spent by process P (summed over resumed runs)
    OUT/results.zarr, OUT/summary.csv   assembled when every chunk is done

Every file is written to a temporary name in the same folder, flushed to disk and renamed, so an
interruption (Ctrl-C, SIGKILL, a full disk) never leaves a half-written part behind.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import subprocess
import time
from importlib import metadata
from pathlib import Path

import numpy as np

MANIFEST = "manifest.json"
FORMAT_VERSION = 2  # 2: success decided after the run; survival metrics; noise_std stored


class StoreError(Exception):
    """The output folder cannot be used as asked (one-line message)."""


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise StoreError(
            f"{path}: could not write ({exc.strerror or exc}); nothing was kept"
        ) from None
    _fsync_dir(path.parent)


def replace_directory(new: Path, final: Path) -> None:
    """Swap a fully written directory into place."""
    old = final.with_name(f".{final.name}.old-{os.getpid()}")
    if final.exists():
        os.replace(final, old)
    os.replace(new, final)
    shutil.rmtree(old, ignore_errors=True)
    _fsync_dir(final.parent)


@contextlib.contextmanager
def lock(out: Path, process_index: int = 0):
    """Hold an exclusive lock on ``out`` for one process of a sweep; refuse a second writer."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        path = out / f".lock-{process_index}"
        handle = open(path, "a+")
    except OSError as exc:
        raise StoreError(f"{out}: output folder is not writable ({exc.strerror or exc})") from None
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise StoreError(
            f"{out}: another quadjax sweep ({holder}) is writing this folder; "
            "wait for it to finish or choose another --out"
        ) from None
    try:
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()}")
        handle.flush()
        yield
    finally:
        fcntl.flock(handle, fcntl.LOCK_UN)
        handle.close()


def read_manifest(out: Path) -> dict:
    try:
        return json.loads((out / MANIFEST).read_text())
    except (OSError, ValueError):
        return {}


OWNED_ENTRIES = (
    MANIFEST, "study.yaml", "parts", "results.zarr", "summary.csv", "trajectories.nc",
    "figures", "report.html", "theorem1.csv", ".theorem1.hash", "pilot.json", "pilot.csv",
)  # fmt: skip


def clear(out: Path) -> None:
    for name in OWNED_ENTRIES:
        path = out / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
    for path in out.glob("timing-*.json"):
        path.unlink()


def open_output(
    out: Path,
    study_hash: str,
    study_yaml: str,
    n_trajectories: int,
    chunk_size: int,
    force: bool,
    writer: bool,
) -> dict:
    """Create, resume or refuse ``out``; return its manifest (whose chunk size wins on resume)."""
    manifest = read_manifest(out)
    if manifest and manifest.get("format") != FORMAT_VERSION and not force:
        raise StoreError(
            f"{out}: was written by an older quadjax (results format {manifest.get('format')}, "
            f"{manifest.get('quadjax', 'version unknown')}); this version "
            f"({package_versions().get('quadjax', 'unknown')}) writes format {FORMAT_VERSION}: "
            "use --force to recompute it or choose another --out"
        )
    if manifest and manifest.get("study_hash") != study_hash:
        if not force:
            raise StoreError(
                f"{out}: holds a different study (hash {manifest.get('study_hash')}, "
                f"{manifest.get('name', '?')}); use --force to start over or choose another --out"
            )
        clear(out)
        manifest = {}
    elif manifest and force:
        clear(out)
        manifest = {}
    if not manifest and not writer:
        return _wait_for_manifest(out, study_hash)
    if not manifest:
        unexpected = [
            p.name
            for p in out.iterdir()
            if not p.name.startswith(".")
            and not p.name.startswith("timing-")
            and p.name not in OWNED_ENTRIES  # e.g. the shipped figures and CSVs of a study
        ]
        if unexpected and not force:
            raise StoreError(
                f"{out}: is not empty and holds no sweep ({', '.join(sorted(unexpected)[:3])}); "
                "use --force or choose another --out"
            )
        name = next((line.split(":", 1)[1].strip() for line in study_yaml.splitlines()
                     if line.startswith("name:")), "?")  # fmt: skip
        manifest = {
            "format": FORMAT_VERSION,
            "quadjax": package_versions().get("quadjax", "unknown"),
            "name": name,
            "study_hash": study_hash,
            "n_trajectories": n_trajectories,
            "chunk_size": chunk_size,
        }
        atomic_write_bytes(out / "study.yaml", study_yaml.encode())
        atomic_write_bytes(out / MANIFEST, json.dumps(manifest, indent=2).encode())
        (out / "parts").mkdir(exist_ok=True)
    return manifest


def _wait_for_manifest(out: Path, study_hash: str, timeout_s: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        manifest = read_manifest(out)
        if manifest.get("study_hash") == study_hash:
            return manifest
        time.sleep(0.2)
    raise StoreError(f"{out}: process 0 did not create the sweep's manifest in {timeout_s:.0f} s")


def remove_stale_temporaries(out: Path) -> None:
    """Delete the temporary files of writers that were killed mid-write.

    Call only once every part is written (no writer is active then).
    """
    for folder in (out, out / "parts"):
        for path in folder.glob(".*.tmp-*"):
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                with contextlib.suppress(OSError):
                    path.unlink()


def part_path(out: Path, chunk: int) -> Path:
    return out / "parts" / f"chunk-{chunk:06d}.npz"


def write_part(out: Path, chunk: int, arrays: dict[str, np.ndarray]) -> None:
    import io

    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    (out / "parts").mkdir(exist_ok=True)
    atomic_write_bytes(part_path(out, chunk), buffer.getvalue())


def read_part(out: Path, chunk: int, names: list[str]) -> dict[str, np.ndarray]:
    path = part_path(out, chunk)
    try:
        with np.load(path) as data:
            return {name: data[name] for name in names}
    except (OSError, KeyError, ValueError) as exc:
        raise StoreError(
            f"{path}: missing or unreadable part ({exc}); rerun to recompute"
        ) from None


def has_part(out: Path, chunk: int, names: list[str]) -> bool:
    """A finished, readable part with every outcome (a damaged one is removed and redone)."""
    path = part_path(out, chunk)
    if not path.exists():
        return False
    try:
        with np.load(path) as data:
            lengths = {len(data[name]) for name in names}
        return len(lengths) == 1
    except Exception:  # a damaged file of any kind is recomputed
        path.unlink(missing_ok=True)
        return False


class DamagedStore(Exception):
    """A zarr or netCDF store that cannot be read: ``variable`` is None when its metadata is."""

    def __init__(self, path: Path, variable: str | None, detail: str):
        super().__init__(f"{path}: {variable or 'metadata'}: {detail}")
        self.path, self.variable, self.detail = path, variable, detail


def load_store(path: Path):
    """Load a ``.zarr`` or ``.nc`` store in memory, variable by variable, so that a damaged
    one is named: raises :class:`DamagedStore`."""
    import xarray as xr

    def detail(exc):
        return str(exc).splitlines()[0] if str(exc) else type(exc).__name__

    try:
        lazy = xr.open_zarr(path) if path.suffix == ".zarr" else xr.open_dataset(path)
    except Exception as exc:  # any damage to the metadata
        raise DamagedStore(path, None, detail(exc)) from None
    with lazy:
        for name in list(lazy.variables):
            try:
                lazy[name].load()
            except Exception as exc:  # a damaged chunk: a decompression or shape error
                raise DamagedStore(path, name, detail(exc)) from None
        return lazy.load()


def damaged_outputs(out: Path) -> list[str]:
    """Check a finished sweep's assembled files before a repair rebuilds them: one line each.

    ``results.zarr`` and ``summary.csv`` are always rebuilt from the parts; a damaged
    ``trajectories.nc`` is removed here, so that it is computed again.
    """
    lines = []
    for name in ("results.zarr", "trajectories.nc"):
        path = out / name
        if not path.exists():
            continue
        try:
            load_store(path)
        except DamagedStore as exc:
            bad = f"variable {exc.variable!r} damaged" if exc.variable else "cannot be opened"
            if name == "trajectories.nc":
                path.unlink()
                lines.append(f"{name}: {bad}; computed again")
            else:
                lines.append(f"{name}: {bad}; rebuilt from the parts")
            continue
        lines.append(f"{name}: sound")
    return lines


def add_wall_time(out: Path, process_index: int, seconds: float) -> None:
    path = out / f"timing-{process_index}.json"
    try:
        total = json.loads(path.read_text())["wall_time_s"]
    except (OSError, ValueError, KeyError):
        total = 0.0
    atomic_write_bytes(path, json.dumps({"wall_time_s": total + seconds}).encode())


def wall_time(out: Path) -> float:
    total = 0.0
    for path in out.glob("timing-*.json"):
        with contextlib.suppress(OSError, ValueError, KeyError):
            total += json.loads(path.read_text())["wall_time_s"]
    return total


def package_versions() -> dict[str, str]:
    versions = {}
    for name in (
        "quadjax",
        "jax",
        "jaxlib",
        "diffrax",
        "equinox",
        "optax",
        "numpy",
        "xarray",
        "zarr",
    ):
        with contextlib.suppress(metadata.PackageNotFoundError):
            versions[name] = metadata.version(name)
    return versions


def git_commit() -> str:
    """Commit of the quadjax source tree, if it is a git checkout."""
    source = Path(__file__).resolve().parent
    try:
        result = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=source, capture_output=True, text=True, timeout=5
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=source, capture_output=True, text=True, timeout=5,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if result.returncode != 0:
        return "unknown"
    return result.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def device_description() -> dict:
    import jax

    return {
        "process_count": jax.process_count(),
        "local_devices": [str(d) for d in jax.local_devices()],
        "global_device_count": jax.device_count(),
        "platform": jax.default_backend(),
    }
