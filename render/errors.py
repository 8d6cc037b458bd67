"""Error types of the renderer (a downstream consumer: it reads only published output)."""
from __future__ import annotations


class RenderError(Exception):
    """Root of every error the renderer raises on purpose."""


class RenderInputError(RenderError):
    """The published output is missing or unusable (names the file or prim at fault)."""


class BackendError(RenderError):
    """The requested Mitsuba variant cannot run here (no GPU, no libLLVM >= 16, ...)."""
