"""``wekf evaluate --heading`` reaches the Tracker (issue 13 item 5: parsed but dropped since b7a3256); so do
``--[no-]chassis-yaw`` and ``--[no-]odometry-yaw``."""

from __future__ import annotations

import argparse
from types import SimpleNamespace

import pytest

from app.commands.evaluate import _eval_config, add_parser
from app.evaluate import Case, run_variant
from recordings.gnss_model import GnssErrorModel


class _Built(Exception):
    def __init__(self, cfg: object) -> None:
        self.cfg = cfg


class _StubTracker:
    """Stands in for filters.tracker.Tracker: records the config it is built with and stops."""

    def __init__(self, rec: object, cfg: object, wminet: object = None) -> None:
        raise _Built(cfg)


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    add_parser(sub, "evaluate", "evaluate")
    return p.parse_args(["evaluate", *argv])


@pytest.mark.parametrize(("argv", "heading"), [((), "gnss"), (("--heading", "truth"), "truth"),
                                               (("--heading", "gnss"), "gnss")])
def test_heading_choice_reaches_the_tracker(monkeypatch: pytest.MonkeyPatch, argv: tuple[str, ...],
                                            heading: str) -> None:
    import filters.tracker

    monkeypatch.setattr(filters.tracker, "Tracker", _StubTracker)
    cfg = _eval_config(_args(*argv), GnssErrorModel())
    rec = SimpleNamespace(name="r", truth=object())
    for variant in ("ekf", "ekf-nhc"):
        with pytest.raises(_Built) as built:
            run_variant(Case(rec, None, "RL"), variant, cfg)  # type: ignore[arg-type]
        assert built.value.cfg.heading == heading


@pytest.mark.parametrize(("argv", "chassis", "odometry"), [
    ((), None, None), (("--no-chassis-yaw",), False, None),
    (("--chassis-yaw", "--no-odometry-yaw"), True, False)])
def test_heading_increment_switches_reach_the_tracker(monkeypatch: pytest.MonkeyPatch, argv: tuple[str, ...],
                                                      chassis: bool | None, odometry: bool | None) -> None:
    import filters.tracker

    monkeypatch.setattr(filters.tracker, "Tracker", _StubTracker)
    cfg = _eval_config(_args(*argv), GnssErrorModel())
    rec = SimpleNamespace(name="r", truth=object())
    with pytest.raises(_Built) as built:
        run_variant(Case(rec, None, "RL"), "ekf-nhc", cfg)  # type: ignore[arg-type]
    assert (built.value.cfg.chassis_yaw, built.value.cfg.odometry_yaw) == (chassis, odometry)
