"""Picking and activating a Mitsuba variant.

drjit reads ``DRJIT_LIBLLVM_PATH`` once, when it is first imported, and Debian's default
LLVM 15 crashes Mitsuba's LLVM backend ("Cannot select fminimum"). So this module locates a
libLLVM >= 16 and exports it *before* anything imports drjit or mitsuba; every other module
of the renderer gets mitsuba through :func:`activate`.
"""
from __future__ import annotations

import glob
import logging
import os
import re
import sys
from pathlib import Path
from types import ModuleType

from render.errors import BackendError

log = logging.getLogger(__name__)

MIN_LLVM_MAJOR = 16
_LLVM_GLOBS = (
    "/usr/lib/*/libLLVM.so.*", "/usr/lib/*/libLLVM-*.so*", "/usr/lib/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*", "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM.dylib", "/usr/local/opt/llvm/lib/libLLVM.dylib",
)
# libLLVM.so.19.1, libLLVM-19.so, libLLVM-16.so.1, /usr/lib/llvm-17/lib/libLLVM.so
_MAJOR_PATTERNS = (re.compile(r"libLLVM[.-]so\.(\d+)"), re.compile(r"libLLVM-(\d+)"),
                   re.compile(r"llvm-(\d+)/"))


def _llvm_major(path: str) -> int | None:
    for pattern in _MAJOR_PATTERNS:
        match = pattern.search(path)
        if match:
            return int(match.group(1))
    return None


def find_libllvm() -> str | None:
    """The newest libLLVM >= 16 on this machine, honouring a usable ``DRJIT_LIBLLVM_PATH``."""
    configured = os.environ.get("DRJIT_LIBLLVM_PATH", "")
    if configured and Path(configured).is_file():
        major = _llvm_major(configured)
        if major is None or major >= MIN_LLVM_MAJOR:
            return configured
        log.warning("DRJIT_LIBLLVM_PATH=%s is LLVM %d; Mitsuba needs >= %d, looking for another",
                    configured, major, MIN_LLVM_MAJOR)
    candidates: list[tuple[int, str]] = []
    for pattern in _LLVM_GLOBS:
        for path in glob.glob(pattern):
            major = _llvm_major(path)
            if major is not None and major >= MIN_LLVM_MAJOR and Path(path).is_file():
                candidates.append((major, path))
    return max(candidates)[1] if candidates else None


def _prepare_llvm_env() -> bool:
    """Export DRJIT_LIBLLVM_PATH if drjit is not loaded yet; True when LLVM >= 16 is usable."""
    path = find_libllvm()
    if "drjit" in sys.modules:
        # Too late to choose a library: trust drjit only if the configured one is good.
        return path is not None and os.environ.get("DRJIT_LIBLLVM_PATH") == path
    if path is None:
        return False
    os.environ["DRJIT_LIBLLVM_PATH"] = path
    return True


def _cuda_works(dr: ModuleType) -> bool:
    try:
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:  # noqa: BLE001 - any driver trouble means "no GPU"
        return False


def activate(requested: str = "auto", threads: int | None = None) -> tuple[ModuleType, str]:
    """Import mitsuba, set the variant and the thread cap; return ``(mitsuba, variant)``.

    ``auto`` tries cuda_ad_rgb (a working GPU), then llvm_ad_rgb (libLLVM >= 16), then
    scalar_rgb. An explicit variant that cannot run raises :class:`BackendError`.
    ``threads`` caps drjit's thread pool (which Mitsuba's scalar renderer shares too).
    """
    llvm_ok = _prepare_llvm_env()
    import drjit as dr
    import mitsuba as mi

    if requested == "auto":
        if _cuda_works(dr):
            variant = "cuda_ad_rgb"
        elif llvm_ok and dr.has_backend(dr.JitBackend.LLVM):
            variant = "llvm_ad_rgb"
        else:
            variant = "scalar_rgb"
    else:
        variant = requested
        if variant.startswith("cuda") and not _cuda_works(dr):
            raise BackendError(f"variant {variant}: no working CUDA device [hint: --variant auto]")
        if variant.startswith("llvm") and not (llvm_ok and dr.has_backend(dr.JitBackend.LLVM)):
            raise BackendError(
                f"variant {variant}: no libLLVM >= {MIN_LLVM_MAJOR} found "
                "[hint: install libllvm19 or set DRJIT_LIBLLVM_PATH]")
    if threads is not None:
        dr.set_thread_count(max(1, int(threads)))
    if mi.variant() != variant:
        mi.set_variant(variant)
    log.info("render variant %s (requested %s, %d threads)", variant, requested, dr.thread_count())
    return mi, variant
