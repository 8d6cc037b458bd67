"""Error types of the renderer (it is a downstream consumer and does not import snowpipe)."""
from __future__ import annotations


class RenderError(Exception):
    """Root of every error the renderer raises on purpose."""


class RenderInputError(RenderError):
    """The published output is missing or unusable (names the file or prim at fault)."""


class BackendError(RenderError):
    """The requested Mitsuba variant cannot run here (no GPU, no libLLVM >= 16, ...)."""
