"""snowpipe: wind-driven snow buildup on USD scenes (Hinks & Museth 2009)."""
from __future__ import annotations

__version__ = "0.1.0"
