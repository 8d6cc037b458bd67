"""Checkpoints of a running ``snowpipe sim``: resume after the last complete frame.

Layout under an output folder ``OUT``::

    checkpoint/manifest.json           names the files below with their sha256, plus the state
    checkpoint/phi_dynamic.NNNN.vdb    phi_dynamic after frame NNNN (sim frame, identity matrix)
    checkpoint/packages.NNNN.npz       packages in flight (``ints`` (N,4) uint64, ``reals`` (N,10))

One checkpoint is one atomic unit: the data files are written first under frame-numbered names
(each through ``snowpipe.plumbing.fsutil.atomic_path``), then ``manifest.json`` is renamed into place,
and only then are the previous checkpoint's files deleted. A process killed at any moment
leaves either the old manifest with its files or the new one with its files. A manifest that
does not parse, or whose files are missing or do not match their sha256, is corrupt:
:func:`load` raises ``CheckpointError`` (``snowpipe sim --restart`` discards it).

The manifest also records which frames were published and assembled under the same settings,
so a rerun of a finished shot, or of an already published ``--frames`` range, does nothing.
This module is core: it never imports ``pxr`` (``scene_layer_paths`` imports it lazily).
"""
from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from snowpipe import __version__
from snowpipe.config import ShotConfig, config_hash, hashed_settings
from snowpipe.core import build_id, native
from snowpipe.exceptions import CheckpointError
from snowpipe.plumbing.fsutil import atomic_path, atomic_write_bytes, atomic_write_text, json_default
from snowpipe.publish.layout import frame_ranges

log = logging.getLogger(__name__)

CHECKPOINT_DIR = "checkpoint"
MANIFEST_NAME = "manifest.json"
#: Version of the manifest layout; a checkpoint with another version is refused as foreign.
FORMAT = 2
_IDENTITY = np.eye(4)

# Accounting keys restore() needs (the rest of the accounting dict is derived).
ACCOUNTING_KEYS = (
    "packages_emitted", "packages_deposited", "packages_lost", "packages_stuck", "packages_slid", "propagations",
    "flushes", "volume_emitted", "volume_deposited", "volume_lost", "volume_unresolved", "volume_slid",
    "volume_drifted",
)


@dataclass
class Checkpoint:
    """The state of a simulation after ``frames_done`` complete frames, plus what was published."""

    config_hash: str  #: snowpipe.config.config_hash over settings, frames and scene fingerprint
    settings: dict[str, Any]  #: cfg.to_dict(), to name the setting that changed
    frames: list[int]  #: the shot's [first, last]
    frames_done: int  #: complete frames simulated (frame first + frames_done - 1 is the last)
    next_package_id: int
    voxel_size_m: float
    accounting: dict[str, Any]
    records: list[dict[str, Any]]  #: the per-frame stats records of frames 1..frames_done
    published: list[int] = field(default_factory=list)  #: frames whose VDB + layer are in OUT
    assembled: list[int] = field(default_factory=list)  #: frames in the last snow.usda assembly
    version: str = ""
    files: dict[str, str] = field(default_factory=dict)  #: file name -> sha256
    #: shot.name, which every published VDB and layer carries ("" in older checkpoints)
    shot_name: str = ""
    #: shot_inputs (snowpipe version, native build, scene layers' sha256), to name a change
    inputs: dict[str, str] = field(default_factory=dict)

    @property
    def last_frame_done(self) -> int:
        """The frame number of the last complete frame (first - 1 when none)."""
        return self.frames[0] + self.frames_done - 1

    def finished(self, publish_from: int, publish_to: int) -> bool:
        """True when frames publish_from..publish_to are published and assembled already."""
        wanted = set(range(publish_from, publish_to + 1))
        return wanted <= set(self.published) and set(self.published) <= set(self.assembled)


def checkpoint_dir(out_dir: Path) -> Path:
    return Path(out_dir) / CHECKPOINT_DIR


def manifest_path(out_dir: Path) -> Path:
    return checkpoint_dir(out_dir) / MANIFEST_NAME


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def scene_layer_paths(scene_path: Path) -> list[Path]:
    """The scene file and every sublayer, reference and payload layer and asset it resolves
    (``UsdUtils.ComputeAllDependencies``), absolute and sorted; only the scene file itself
    when they cannot be computed (ingest reports why)."""
    scene_path = Path(scene_path).absolute()
    paths = [scene_path]
    try:
        from pxr import UsdUtils

        layers, assets, _unresolved = UsdUtils.ComputeAllDependencies(str(scene_path))
        paths += [Path(layer.realPath) for layer in layers if layer.realPath]
        paths += [Path(asset) for asset in assets]
    except Exception as exc:  # noqa: BLE001 - the top file alone still identifies the scene
        log.debug("scene dependencies of %s not computed: %s", scene_path, exc)
    return sorted(set(p.absolute() for p in paths))


def scene_digests(scene_path: Path) -> dict[str, str]:
    """sha256 of each of ``scene_layer_paths`` by POSIX path, in their order ("unreadable" for
    a dependency that cannot be read). Call it after the scene ingested cleanly."""
    digests = {}
    for path in scene_layer_paths(scene_path):
        try:
            digests[path.as_posix()] = sha256_file(path)
        except OSError:
            digests[path.as_posix()] = "unreadable"
    return digests


def shot_inputs(cfg: ShotConfig) -> dict[str, str]:
    """What a checkpoint was simulated from besides its settings, to name what changed: the
    snowpipe version, the native build's sha256 and each scene layer's (:func:`scene_digests`)."""
    return {"snowpipe": __version__, "native build": build_id(), **scene_digests(cfg.scene_path)}


def changed_input(old: dict[str, str], new: dict[str, str]) -> str | None:
    """The first input of :func:`shot_inputs` that differs, in words; None when none does (or
    ``old`` is from a checkpoint that did not record them)."""
    if not old:
        return None
    if old.get("snowpipe") != new.get("snowpipe"):
        return f"snowpipe {old.get('snowpipe')} then, {new.get('snowpipe')} now"
    if old.get("native build") != new.get("native build"):
        return "the native core was rebuilt"
    for path in sorted(set(old) | set(new)):
        if old.get(path) != new.get(path):
            if path not in new:
                return f"the scene no longer uses {path}"
            return f"{path} is new to the scene" if path not in old else f"{path} changed"
    return None


def load(out_dir: Path) -> Checkpoint | None:
    """The checkpoint under ``OUT/checkpoint``, verified; None when there is none.

    @throw CheckpointError naming the file when the manifest does not parse or a file it names
    is missing or does not match its sha256 (truncated, overwritten).
    """
    path = manifest_path(out_dir)
    if not path.exists():
        return None
    hint = "; rerun with --restart to discard the checkpoint and simulate from the first frame"
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: corrupt checkpoint manifest ({_short(exc)}){hint}") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        found = raw.get("format") if isinstance(raw, dict) else type(raw).__name__
        raise CheckpointError(f"{path}: checkpoint format {found!r} is not {FORMAT}{hint}")
    raw.pop("format")
    try:
        ckpt = Checkpoint(**raw)
        _check_types(ckpt)
    except (TypeError, ValueError, KeyError) as exc:
        raise CheckpointError(f"{path}: corrupt checkpoint manifest ({_short(exc)}){hint}") from None
    for name, digest in ckpt.files.items():
        file = checkpoint_dir(out_dir) / name
        if Path(name).name != name or not file.is_file():
            raise CheckpointError(f"{file}: checkpoint file named in {MANIFEST_NAME} is missing{hint}")
        if sha256_file(file) != digest:
            raise CheckpointError(f"{file}: checkpoint file is corrupt or truncated "
                                  f"(sha256 differs from {MANIFEST_NAME}){hint}")
    return ckpt


def _check_types(ckpt: Checkpoint) -> None:
    if not (isinstance(ckpt.frames, list) and len(ckpt.frames) == 2 and all(isinstance(f, int) for f in ckpt.frames)):
        raise ValueError(f"frames {ckpt.frames!r} is not [first, last]")
    if not isinstance(ckpt.frames_done, int) or not 0 <= ckpt.frames_done <= ckpt.frames[1] - ckpt.frames[0] + 1:
        raise ValueError(f"frames_done {ckpt.frames_done!r} is outside the shot's frames")
    if len(ckpt.records) != ckpt.frames_done:
        raise ValueError(f"{len(ckpt.records)} stats records for {ckpt.frames_done} frames")
    if not isinstance(ckpt.voxel_size_m, float) or not math.isfinite(ckpt.voxel_size_m) or ckpt.voxel_size_m <= 0:
        raise ValueError(f"voxel_size_m {ckpt.voxel_size_m!r} is not a positive number")
    missing = [k for k in ACCOUNTING_KEYS if k not in ckpt.accounting]
    if missing:
        raise KeyError(f"accounting lacks {missing[0]}")
    required = {_phi_name(ckpt.frames_done), _packages_name(ckpt.frames_done)}
    if ckpt.frames_done and not required <= set(ckpt.files) <= required | {_wind_name(ckpt.frames_done)}:
        raise ValueError(f"files {sorted(ckpt.files)} are not this checkpoint's")


def _phi_name(frames_done: int) -> str:
    return f"phi_dynamic.{frames_done:04d}.vdb"


def _packages_name(frames_done: int) -> str:
    return f"packages.{frames_done:04d}.npz"


def _wind_name(frames_done: int) -> str:
    return f"wind.{frames_done:04d}.npz"


_WIND_ARRAYS = ("counters", "reals", "solid", "velocity", "potential")


def _write_npz(path: Path, **arrays: np.ndarray) -> str:
    """Write ``arrays`` to ``path`` as an npz, atomically; returns the file's sha256."""
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    data = buffer.getvalue()
    atomic_write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


def save(out_dir: Path, ckpt: Checkpoint, sim: Any, wind: Any = None) -> None:
    """Write ``sim``'s state after ``ckpt.frames_done`` frames as the checkpoint, atomically.

    ``ckpt`` carries everything but the grid and the packages, which come from ``sim`` (a
    native SnowSimulation). A ``wind`` with a solver
    (``FluidWind``) adds its state, so that a resumed fluid shot matches an uninterrupted one.
    Updates ``ckpt.files``.
    """
    folder = checkpoint_dir(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    files: dict[str, str] = {}
    if ckpt.frames_done:
        phi = folder / _phi_name(ckpt.frames_done)
        with atomic_path(phi) as tmp:
            native().write_vdb(str(tmp), [sim.phi_dynamic], ["surface"], {"snowpipe:checkpoint": "1"},
                               _IDENTITY, 1.0)
        files[phi.name] = sha256_file(phi)
        ints, reals = sim.packages()
        name = _packages_name(ckpt.frames_done)
        files[name] = _write_npz(folder / name, ints=np.ascontiguousarray(ints, dtype=np.uint64),
                                 reals=np.ascontiguousarray(reals, dtype=np.float64))
        if hasattr(wind, "state"):
            name = _wind_name(ckpt.frames_done)
            files[name] = _write_npz(folder / name, **dict(zip(_WIND_ARRAYS, wind.state())))
    ckpt.files = files
    write_manifest(out_dir, ckpt)


def write_manifest(out_dir: Path, ckpt: Checkpoint) -> None:
    """Rename a new manifest into place (the commit point), then drop files it does not name."""
    folder = checkpoint_dir(out_dir)
    from snowpipe.plumbing.signals import kill_point

    kill_point("checkpoint", ckpt.last_frame_done)
    text = json.dumps({"format": FORMAT, **asdict(ckpt)}, indent=1, sort_keys=True, default=json_default)
    atomic_write_text(folder / MANIFEST_NAME, text + "\n")
    for stale in folder.iterdir():
        if stale.name != MANIFEST_NAME and stale.name not in ckpt.files and not stale.name.startswith("."):
            stale.unlink(missing_ok=True)


def has_wind_state(ckpt: Checkpoint) -> bool:
    """Whether the checkpoint holds a fluid wind's state (older checkpoints do not)."""
    return _wind_name(ckpt.frames_done) in ckpt.files


def restore(sim: Any, ckpt: Checkpoint, out_dir: Path, wind: Any = None) -> None:
    """Put ``sim`` (freshly built for the same settings) and, when the checkpoint has its state,
    ``wind`` (the FluidWind ``sim`` was built with) into the checkpoint's state."""
    if not ckpt.frames_done:
        return
    folder = checkpoint_dir(out_dir)
    phi_path = folder / _phi_name(ckpt.frames_done)
    wind_arrays = None
    try:
        phi = native().read_vdb_grid(str(phi_path), "surface", ckpt.voxel_size_m, 1.0)
        with np.load(folder / _packages_name(ckpt.frames_done)) as data:
            ints = np.ascontiguousarray(data["ints"], dtype=np.uint64).reshape(-1, 4)
            reals = np.ascontiguousarray(data["reals"], dtype=np.float64).reshape(-1, 10)
        if hasattr(wind, "set_state") and has_wind_state(ckpt):
            with np.load(folder / _wind_name(ckpt.frames_done)) as data:
                wind_arrays = [np.ascontiguousarray(data[k]) for k in _WIND_ARRAYS]
    except (RuntimeError, ValueError, OSError, KeyError) as exc:
        raise CheckpointError(f"{folder}: cannot read the checkpoint ({_short(exc)}); "
                              f"rerun with --restart to discard it") from None
    accounting = {k: ckpt.accounting[k] for k in ACCOUNTING_KEYS}
    sim.restore(phi, ints, reals, accounting, ckpt.frames_done, int(ckpt.next_package_id))
    if wind_arrays is not None:
        try:
            wind.set_state(*wind_arrays)  # after sim.restore, whose update_solids it overrides
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f"{folder / _wind_name(ckpt.frames_done)}: the wind state does not fit "
                                  f"this shot's fluid grid ({_short(exc)}); rerun with --restart") from None


def discard(out_dir: Path) -> None:
    """Remove ``OUT/checkpoint`` (``--restart``)."""
    folder = checkpoint_dir(out_dir)
    if folder.is_dir():
        shutil.rmtree(folder)
    elif folder.exists():
        folder.unlink()


def changed_setting(old: dict[str, Any], new: dict[str, Any]) -> str | None:
    """The first dotted key whose value differs between two cfg.to_dict() results."""
    for section in sorted(set(old) | set(new)):
        a, b = old.get(section, {}), new.get(section, {})
        if not isinstance(a, dict) or not isinstance(b, dict):
            if a != b:
                return section
            continue
        for key in sorted(set(a) | set(b)):
            if a.get(key) != b.get(key):
                return f"{section}.{key} (checkpoint {a.get(key)!r}, now {b.get(key)!r})"
    return None


def _short(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[-1] if text else type(exc).__name__


def shot_hash(cfg: ShotConfig, inputs: dict[str, str] | None = None) -> str:
    """The checkpoint key: settings (config_hash), the shot's last frame, the scene fingerprint
    (scene file and the layers it uses), the snowpipe version and the native build.

    The last frame is included because the per-frame snowfall is the shot's total over its frame
    count (``SimulationSettings.frame_count``): extending a shot changes every frame. ``inputs``:
    :func:`shot_inputs`, when the caller has them already.
    """
    inputs = shot_inputs(cfg) if inputs is None else inputs
    # The scene's layers as `path\0sha256\n` lines: bytes that change when any of them does.
    scene = "".join(f"{path}\0{digest}\n" for path, digest in inputs.items()
                    if path not in ("snowpipe", "native build"))
    last = cfg.shot.frames[1]
    extra = f"last_frame={last}\0snowpipe={inputs['snowpipe']}\0native={inputs['native build']}\0{scene}".encode()
    return config_hash(cfg, extra=extra)


def check_shot_name(cfg: ShotConfig, ckpt: Checkpoint, out_dir: Path) -> None:
    """CheckpointError when frames were published under another ``shot.name``: not a simulation
    setting, but every published VDB and layer carries it, so a resumed run would publish the
    rest of the shot under another name. (Checked once the scene has been read, so that a bad
    scene is what a bad shot reports.)"""
    if ckpt.shot_name and ckpt.shot_name != cfg.shot.name and ckpt.published:
        raise CheckpointError(
            f"{manifest_path(out_dir)}: shot.name is {cfg.shot.name!r}, but frames "
            f"{frame_ranges(ckpt.published)} were published as {ckpt.shot_name!r}; put the old name back to "
            f"resume, or rerun with --restart to publish the shot again under the new one")


def check_settings(cfg: ShotConfig, ckpt: Checkpoint, out_dir: Path) -> None:
    """CheckpointError naming the first setting that differs from the checkpoint's."""
    changed = changed_setting(ckpt.settings, json.loads(json.dumps(hashed_settings(cfg))))
    if changed is not None:
        raise CheckpointError(
            f"{manifest_path(out_dir)}: the checkpoint was written with other settings: "
            f"{changed}; rerun with --restart to discard it and simulate from frame {cfg.shot.frames[0]}, "
            f"or use another --out")
