"""snowpipe.core: the one gateway to the native module (version check, error translation)."""
from __future__ import annotations

import pytest

import snowpipe
from snowpipe import core
from snowpipe.cli import run_guarded
from snowpipe.exceptions import SnowpipeError


def test01_built_module_matches_the_package() -> None:
    assert core.native().__version__ == snowpipe.__version__


def test02_a_module_built_for_another_version_is_refused_in_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    """A stale build (another checkout's or version's module) must not run: one line says what to do."""
    module = core.native()
    core.native.cache_clear()
    monkeypatch.setattr(module, "__version__", "0.0.0-stale")
    try:
        with pytest.raises(SnowpipeError) as err:
            core.native()
        message = str(err.value)
        assert "\n" not in message and "0.0.0-stale" in message and snowpipe.__version__ in message
        assert "./setup.sh" in message
    finally:
        monkeypatch.undo()
        core.native.cache_clear()
    assert core.native() is module


def test03_native_invalid_argument_is_bad_input_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    """std::invalid_argument (a ValueError in Python) becomes NativeInputError at the gateway, so the
    CLI reports it as bad input (exit 2) naming the context, not as an internal error (exit 1)."""
    def body() -> int:
        with core.native_errors("wind.fluid_resolution"):
            core.native().FluidSolver((0.0, 0.0, 0.0), -1.0, (4, 4, 4))
        return 0

    assert run_guarded(body) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "wind.fluid_resolution: " in err and "cell_size must be positive" in err
    assert "internal error" not in err


def test04_angle_of_repose_and_band_width_come_from_the_core() -> None:
    """Paper 4.1 at -5 C (15.378 deg, the README's table) and paper 4.3's band, ceil(r/dx) + 3."""
    assert core.angle_of_repose(-5.0) == pytest.approx(15.378, abs=1e-3)
    assert core.narrow_band_half_width(0.05, 0.01) == 8
