"""Farm job writers: one shot becomes a Sim -> Render -> Dailies job for OpenJD or OpenCue.

The job has three steps (OpenJD) or layers (OpenCue):

1. ``Sim``: one task for the whole shot, ``snowpipe sim SHOT --frames A-B --out OUT --wait S``.
   The simulation is sequential in time, so it cannot be split; a retried task resumes from
   the last checkpoint (waiting out a lost host's lock lease first).
2. ``Render``: one task per chunk of frames, ``snowpipe render SHOT --frames A-B --out OUT``,
   after all of Sim. Chunks share OUT's lock, so any number run at once.
3. ``Dailies``: ``snowpipe dailies OUT --out OUT/dailies``, after all of Render.

OpenJD (``jobtemplate-2023-09``) gets job parameters for the shot folder, the output folder,
the ``snowpipe`` executable and extra arguments; the template is checked with ``openjd.model``
before it is written. OpenCue gets an XML job spec from PyOutline (``outline``), with absolute
paths baked into each layer's command, since a Cue spec has no job parameters.
"""
from __future__ import annotations

import json
import logging
import os
import shlex
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from snowpipe.config import ShotConfig
from snowpipe.exceptions import OutputError
from snowpipe.plumbing.fsutil import atomic_write_text
from snowpipe.plumbing.lock import LEASE_TTL_S
from snowpipe.plumbing.resources import ResourceEstimate

log = logging.getLogger(__name__)

ENGINES = ("openjd", "opencue")
DEFAULT_CHUNK = 8
OPENJD_SPEC = "jobtemplate-2023-09"

# Runs `$0 "$@" <extra words>`: the last job parameter holds extra arguments as shell words
# (e.g. "--set grid.resolution=32"), which one argv entry cannot carry; bash splits them.
_WITH_EXTRA_WORDS = 'eval "extra=($1)"; shift; exec "$0" "$@" "${extra[@]}"'
# A Sim retried on another host after its first host was lost finds that host's lease on OUT
# still valid for up to one TTL: it waits that out rather than failing (snowpipe.plumbing.lock).
SIM_LOCK_WAIT_ARGS = ["--wait", f"{2 * LEASE_TTL_S:g}"]


@dataclass(frozen=True)
class FarmJob:
    """Everything a job writer needs; paths are absolute."""

    cfg: ShotConfig
    out_dir: Path  # where `snowpipe sim` publishes (OUT)
    chunk: int = DEFAULT_CHUNK  # frames per Render task
    threads: int | None = None  # --threads for sim and render; None = each task's CPU affinity
    overrides: tuple[str, ...] = ()  # --set texts, passed on to sim and render
    snowpipe: str = "snowpipe"  # the executable the farm runs
    estimate: ResourceEstimate | None = None  # memory hint for the Sim step / layer

    @property
    def job_name(self) -> str:
        return f"snowpipe_{self.cfg.shot.name}"


def frame_chunks(first: int, last: int, chunk: int) -> list[tuple[int, int]]:
    """Inclusive ``(start, end)`` ranges of at most ``chunk`` frames covering first..last."""
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    return [(start, min(start + chunk - 1, last)) for start in range(first, last + 1, chunk)]


def render_range(cfg: ShotConfig) -> tuple[int, int]:
    """The frames ``snowpipe render`` is asked for: the sim frames and the turntable's, which
    are numbered from the first frame and run past the last on a short shot (the range
    ``render.pipeline.full_frame_range`` gives for the published stage)."""
    first, last = cfg.shot.frames
    return first, max(last, first + cfg.render.turntable_frames - 1)


def _frames_text(first: int, last: int) -> str:
    return f"{first}-{last}"


def _threads_args(job: FarmJob, value: str) -> list[str]:
    return ["--threads", value] if job.threads is not None else []


def _overrides_args(overrides: Sequence[str]) -> list[str]:
    """``--set`` for each override: sim and render both read shot.toml, so both take them. They
    go in the commands themselves, so that extra arguments given at submission add to them
    rather than replace them."""
    return [word for text in overrides for word in ("--set", text)]


# --------------------------------------------------------------------------------------------
# OpenJD
# --------------------------------------------------------------------------------------------


def _relative_default(path: Path, template_dir: Path, param: str) -> str | None:
    """A PATH default relative to the template's folder, or None where it would walk up.

    openjd-model joins a PATH default to the job template's folder and refuses absolute
    defaults and ones that leave that folder, so those become required parameters.
    """
    relative = Path(os.path.relpath(path, template_dir))
    if relative.parts and relative.parts[0] == "..":
        log.warning("%s %s is outside the job file's folder %s: no default, pass -p %s=PATH",
                    param, path, template_dir, param)
        return None
    return relative.as_posix()


def _path_param(name: str, description: str, data_flow: str, default: str | None) -> dict[str, Any]:
    param: dict[str, Any] = {"name": name, "type": "PATH", "objectType": "DIRECTORY",
                             "dataFlow": data_flow, "description": description}
    if default is not None:
        param["default"] = default
    return param


def _bash_with_extra(extra_param: str, argv: list[str]) -> dict[str, Any]:
    return {"command": "bash",
            "args": ["-c", _WITH_EXTRA_WORDS, "{{Param.Snowpipe}}", f"{{{{Param.{extra_param}}}}}", *argv]}


def _openjd_host_requirements(job: FarmJob) -> dict[str, Any]:
    """Memory (MiB, from the estimate) and vCPUs (--threads) for the Sim step; `openjd run` ignores them."""
    amounts = []
    if job.estimate is not None:
        amounts.append({"name": "amount.worker.memory", "min": job.estimate.memory_mib})
    if job.threads is not None:
        amounts.append({"name": "amount.worker.vcpu", "min": job.threads})
    return {"amounts": amounts} if amounts else {}


def openjd_template(job: FarmJob, template_dir: Path) -> dict[str, Any]:
    """The OpenJD job template as a dict; PATH defaults are relative to ``template_dir``."""
    cfg = job.cfg
    first, last = cfg.shot.frames
    overrides = _overrides_args(job.overrides)
    params: list[dict[str, Any]] = [
        _path_param("ShotDir", "shot folder holding shot.toml", "IN",
                    _relative_default(cfg.shot_dir, template_dir, "ShotDir")),
        _path_param("OutDir", "output folder: published USD, VDBs, renders, dailies", "OUT",
                    _relative_default(job.out_dir, template_dir, "OutDir")),
        {"name": "Snowpipe", "type": "STRING", "default": job.snowpipe,
         "description": "the snowpipe executable on the worker"},
        {"name": "SimArgs", "type": "STRING", "default": "",
         "description": "extra `snowpipe sim` arguments as shell words, e.g. --max-memory 16G "
                        "(the farm verb's --set overrides are in the command already)"},
        {"name": "RenderArgs", "type": "STRING", "default": "",
         "description": "extra `snowpipe render` arguments as shell words, e.g. --spp 16"},
    ]
    threads: list[str] = []
    if job.threads is not None:
        params.append({"name": "Threads", "type": "INT", "default": job.threads, "minValue": 1,
                       "description": "--threads for sim and render"})
        threads = _threads_args(job, "{{Param.Threads}}")
    sim = {
        "name": "Sim",
        "description": "the whole shot in one task: the simulation is sequential; a retry resumes",
        "script": {"actions": {"onRun": _bash_with_extra("SimArgs", [
            "sim", "{{Param.ShotDir}}", "--frames", _frames_text(first, last),
            "--out", "{{Param.OutDir}}", *SIM_LOCK_WAIT_ARGS, *threads, *overrides])}},
    }
    requirements = _openjd_host_requirements(job)
    if requirements:
        sim["hostRequirements"] = requirements
    render = {
        "name": "Render",
        "description": f"frames in chunks of {job.chunk}",
        "dependencies": [{"dependsOn": "Sim"}],
        "parameterSpace": {"taskParameterDefinitions": [{
            "name": "Frames", "type": "STRING",
            "range": [_frames_text(a, b) for a, b in frame_chunks(*render_range(cfg), job.chunk)]}]},
        "script": {"actions": {"onRun": _bash_with_extra("RenderArgs", [
            "render", "{{Param.ShotDir}}", "--frames", "{{Task.Param.Frames}}",
            "--out", "{{Param.OutDir}}", *threads, *overrides])}},
    }
    dailies = {
        "name": "Dailies",
        "dependencies": [{"dependsOn": "Render"}],
        "script": {"actions": {"onRun": {
            "command": "{{Param.Snowpipe}}",
            "args": ["dailies", "{{Param.OutDir}}", "--out", "{{Param.OutDir}}/dailies"]}}},
    }
    return {"specificationVersion": OPENJD_SPEC, "name": job.job_name,
            "parameterDefinitions": params, "steps": [sim, render, dailies]}


def check_openjd_template(template: dict[str, Any]) -> None:
    """Decode with openjd-model; a failure is a bug in this writer, so it is not a ConfigError."""
    from openjd.model import DocumentType, decode_job_template, document_string_to_object

    # Round-trip through JSON text so what is checked is exactly what gets written.
    decode_job_template(template=document_string_to_object(
        document=json.dumps(template), document_type=DocumentType.JSON))


def write_openjd(job: FarmJob, path: Path) -> Path:
    """Write the OpenJD template (YAML, or JSON for a ``.json`` path) atomically; return it."""
    path = Path(path).absolute()
    template = openjd_template(job, path.parent)
    check_openjd_template(template)
    if path.suffix.lower() == ".json":
        text = json.dumps(template, indent=2) + "\n"
    else:
        import yaml  # openjd-model's own dependency

        text = yaml.safe_dump(template, sort_keys=False, width=1000)
    atomic_write_text(path, text)
    log.info("wrote OpenJD job %s (%s)", path, job.job_name)
    return path


# --------------------------------------------------------------------------------------------
# OpenCue
# --------------------------------------------------------------------------------------------


def _cue_command(job: FarmJob, verb: str, frames: str) -> str:
    argv = [job.snowpipe, verb, str(job.cfg.shot_dir), "--frames", frames, "--out", str(job.out_dir),
            *(SIM_LOCK_WAIT_ARGS if verb == "sim" else []), *_threads_args(job, str(job.threads))]
    if verb in ("sim", "render"):
        argv += _overrides_args(job.overrides)
    # Cuebot replaces #FRAME_START# / #FRAME_END# with the first / last frame of the chunk.
    return shlex.join(argv)


def opencue_spec(job: FarmJob) -> str:
    """The OpenCue XML job spec, serialized by PyOutline without a Cuebot."""
    import outline
    import outline.cuerun
    from outline.depend import DependType
    from outline.modules.shell import Shell

    first, last = job.cfg.shot.frames
    chunked = "#FRAME_START#-#FRAME_END#"
    ol = outline.Outline(job.job_name, shot=job.cfg.shot.name)
    sim_args: dict[str, Any] = {"range": _frames_text(first, last), "chunk": last - first + 1}
    render_args: dict[str, Any] = {"range": _frames_text(*render_range(job.cfg)), "chunk": job.chunk}
    if job.threads is not None:
        sim_args["cores"] = render_args["cores"] = job.threads
    if job.estimate is not None:
        sim_args["memory"] = f"{job.estimate.memory_mib}m"
    # Sim: one task spanning the shot (one chunk of all frames), so a retry resumes in place.
    sim = Shell("Sim", command=_cue_command(job, "sim", chunked), **sim_args)
    render = Shell("Render", command=_cue_command(job, "render", chunked), **render_args)
    dailies = Shell("Dailies", range=f"{first}-{first}", chunk=1,
                    command=shlex.join([job.snowpipe, "dailies", str(job.out_dir),
                                        "--out", str(job.out_dir / "dailies")]))
    for layer in (sim, render, dailies):
        ol.add_layer(layer)
    render.depend_on(sim, DependType.LayerOnLayer)
    dailies.depend_on(render, DependType.LayerOnLayer)
    # Outline.setup() creates a session folder under outline's session_dir (~/.opencue by
    # default); point it at a scratch folder, since nothing is launched from here.
    saved = outline.config.get("outline", "session_dir")
    with tempfile.TemporaryDirectory(prefix="snowpipe-outline-") as scratch:
        outline.config.set("outline", "session_dir", scratch)
        try:
            return outline.cuerun.OutlineLauncher(ol).serialize(use_pycuerun=False)
        finally:
            outline.config.set("outline", "session_dir", saved)


def write_opencue(job: FarmJob, path: Path) -> Path:
    path = Path(path).absolute()
    atomic_write_text(path, opencue_spec(job) + "\n")
    log.info("wrote OpenCue job spec %s (%s)", path, job.job_name)
    return path


# --------------------------------------------------------------------------------------------


def estimate_for_shot(cfg: ShotConfig) -> ResourceEstimate:
    """Resource estimate from the shot's scene (loads it through snowpipe.ingest)."""
    from snowpipe.ingest import load_scene
    from snowpipe.plumbing.resources import estimate

    scene = load_scene(cfg.scene_path)
    lo, hi = scene.bounds()
    return estimate(cfg, lo, hi, scene.surface_area(), scene.up_axis)


#: The job file suffixes each engine's format is written under (an OpenJD template is YAML or
#: JSON by suffix; a Cue spec is XML), so a job file's name says what it holds.
JOB_SUFFIXES: dict[str, tuple[str, ...]] = {"openjd": (".yaml", ".yml", ".json"), "opencue": (".xml",)}


def write_job(job: FarmJob, engine: str, path: Path) -> Path:
    """Write ``job`` for ``engine`` (``openjd`` or ``opencue``) to ``path``."""
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    path = check_job_path(path, engine)
    return write_openjd(job, path) if engine == "openjd" else write_opencue(job, path)


def check_job_path(path: Path, engine: str | None = None) -> Path:
    """``path`` if a job file may be written there: OutputError for a folder, for a file that
    is not an earlier job of ours (a shot.toml, a scene, anything the user had), or for a suffix
    that is not ``engine``'s (:data:`JOB_SUFFIXES`)."""
    path = Path(path)
    allowed = JOB_SUFFIXES.get(engine or "", ())
    if engine is not None and path.suffix.lower() not in allowed:
        raise OutputError(f"{path}: --engine {engine} writes {' or '.join(allowed)} files, not "
                          f"{path.suffix or 'a name without a suffix'}; name the job file accordingly")
    if path.is_dir():
        raise OutputError(f"{path}: is a folder; --out names the job file to write")
    if path.exists() and not is_snowpipe_job(path):
        raise OutputError(f"{path}: exists and is not a job file snowpipe wrote; choose another --out, "
                          f"or move it away")
    return path


def is_snowpipe_job(path: Path) -> bool:
    """Whether ``path`` holds a job this module wrote (an OpenJD template or a Cue spec whose
    job is named ``snowpipe_<shot>``), which a new ``farm --out`` may replace."""
    try:
        text = Path(path).read_text(errors="replace")
    except OSError:
        return False
    if text.lstrip().startswith("<"):
        import xml.etree.ElementTree as ET

        try:
            root = ET.fromstring(text)
        except ET.ParseError:
            return False
        return any((job.get("name") or "").startswith("snowpipe_") for job in root.iter("job"))
    import yaml  # openjd-model's own dependency; JSON is YAML

    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError:
        return False
    return (isinstance(doc, dict) and doc.get("specificationVersion") == OPENJD_SPEC
            and str(doc.get("name", "")).startswith("snowpipe_"))
