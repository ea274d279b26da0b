"""The one START:END parser of every verb: values, and the errors argparse reports for bad ones."""

from __future__ import annotations

import argparse

import pytest

from app.cli import main
from app.commands.arguments import join_negative_windows, time_window


def test_time_window_parses_seconds():
    assert time_window("60:90") == (60.0, 90.0)
    assert time_window("0:0.5") == (0.0, 0.5)


@pytest.mark.parametrize("text, message", [
    ("60", "expected START:END"), ("a:b", "expected START:END"), ("1:2:3", "expected START:END"),
    ("5:5", "0 <= START < END"), ("9:3", "0 <= START < END"), ("-10:-5", "0 <= START < END"),
    ("0:inf", "finite"), ("nan:1", "finite"),
])
def test_time_window_refuses_bad_values(text, message):
    with pytest.raises(argparse.ArgumentTypeError, match=message):
        time_window(text)


def test_negative_window_is_joined_to_its_option_only():
    joined = join_negative_windows(["replay", "--outage", "-10:-5", "-v"])
    assert joined == ["replay", "--outage=-10:-5", "-v"]
    assert join_negative_windows(["--outage", "10:20", "-q"]) == ["--outage", "10:20", "-q"]
    assert join_negative_windows(["--outage=-1:2"]) == ["--outage=-1:2"]


@pytest.mark.parametrize("verb, option", [("replay", "--outage"), ("simulate", "--gnss-outage"),
                                          ("import-wid", "--gnss-outage")])
def test_every_verb_refuses_a_negative_window_by_name(verb, option, tmp_path, capsys):
    extra = {"replay": [], "simulate": [str(tmp_path / "o.wekf")],
             "import-wid": [str(tmp_path), str(tmp_path / "o.wekf")]}[verb]
    with pytest.raises(SystemExit) as exc:
        main([verb, *extra, option, "-10:-5"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {option}: '-10:-5': need 0 <= START < END" in err


def test_wminet_anchor_arguments_reach_every_run_config():
    from app.commands.replay import add_common_arguments
    from app.presets import PRESETS
    from app.sources import run_specs

    assert PRESETS["wekf"].tracker_config("RL").wminet_anchor == "dr"  # the paper's reading
    assert PRESETS["wekf-filter"].tracker_config("RL").wminet_anchor == "filter"
    assert PRESETS["wekf-dr-truthyaw"].tracker_config("RL").wminet_chain_heading == "truth"
    p = argparse.ArgumentParser()
    add_common_arguments(p)
    args = p.parse_args(["--wminet-anchor", "filter", "--wminet-reanchor-s", "7.5"])
    assert (args.wminet_anchor, args.wminet_reanchor_s) == ("filter", 7.5)
    specs = run_specs(["wekf", "wekf-filter"], "RL", wminet_anchor=args.wminet_anchor,
                      wminet_reanchor_s=args.wminet_reanchor_s)
    assert [(s.config.wminet_anchor, s.config.wminet_reanchor_s) for s in specs] == [("filter", 7.5)] * 2
    with pytest.raises(SystemExit):
        p.parse_args(["--wminet-anchor", "chain"])


@pytest.mark.parametrize(("argv", "fitted"), [(["--loto"], True), (["--loto", "--no-fit-noise"], False),
                                              (["--loto", "--fit-noise"], True), ([], False),
                                              (["--fit-noise"], True)])
def test_leave_one_trial_out_fits_the_noise_unless_told_not_to(argv, fitted):
    """--loto fits the noise per fold on its training trials by default; --no-fit-noise is the declared
    profile (the comparison)."""
    from app.commands.evaluate import add_parser, fit_noise_on

    sub = argparse.ArgumentParser().add_subparsers()
    p = add_parser(sub, "evaluate", "")
    assert fit_noise_on(p.parse_args(argv)) is fitted
