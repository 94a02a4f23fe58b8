"""Every command-line option's default is the config tree's: the help shows it, giving no
option yields exactly the base config, and giving each option its shown default changes
nothing. Configs are frozen and checked at entry."""
from __future__ import annotations

import argparse
import dataclasses

import pytest

from mosculp import cli
from mosculp.config import (BatchConfig, FitConfig, RenderConfig, RunConfig, SculptConfig, TemporalConfig,
                            TrackConfig, field_docs, span_frame)
from mosculp.errors import MosculpError

POSITIONAL = {"track": ["v.mp4", "-o", "w"], "fit": ["w"], "sculpt": ["w"], "render": ["w"],
              "run": ["v.mp4", "-o", "w"], "demo": [], "batch": ["a.mp4", "-o", "out"], "serve": []}


def subparsers() -> dict[str, argparse.ArgumentParser]:
    ap = cli.build_parser()
    action = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


@pytest.mark.parametrize("command", list(POSITIONAL))
def test_no_option_gives_the_base_config(command):
    args = cli.build_parser().parse_args([command] + POSITIONAL[command])
    assert cli.config_from(args) == args.base
    expected = {"track": TrackConfig(), "fit": FitConfig(), "sculpt": SculptConfig(), "render": RenderConfig(),
                "run": RunConfig(), "demo": RunConfig.demo(), "batch": BatchConfig()}.get(command)
    if expected is not None:
        assert args.base == expected


@pytest.mark.parametrize("command", list(POSITIONAL))
def test_each_shown_default_is_the_config_value(command):
    p = subparsers()[command]
    base = p.get_default("base")
    n = 0
    for o in p.get_default("options"):
        value = cli.get_path(base, o.path)
        action = next(a for a in p._actions if a.dest == o.dest)
        if o.negate or o.flag_true:
            assert value is o.negate, o.flag     # the flag changes the default
            continue
        shown = o.to_option(value)
        if value is not None:
            assert f"(default {shown})" in action.help.replace("%%", "%"), (o.flag, action.help)
            args = cli.build_parser().parse_args([command] + POSITIONAL[command] + [o.flag, str(shown)])
            assert cli.config_from(args) == base, o.flag                 # its own default changes nothing
        n += 1
        assert action.help.strip(), o.flag
    print(f"{command}: {n} valued options match the config tree")


def test_options_reach_their_fields_with_units():
    args = cli.build_parser().parse_args(["run", "v.mp4", "-o", "w", "--tol", "2", "--detail", "4",
                                          "--print-size", "18", "--from", "2.5s", "--to", "40", "--no-shadows",
                                          "--format", "stl,glb", "--person", "2", "--device", "cpu"])
    cfg = cli.config_from(args)
    assert cfg.sculpt.tol == pytest.approx(0.02) and cfg.sculpt.detail == pytest.approx(0.004)
    assert cfg.sculpt.print_size == pytest.approx(0.18)
    assert cfg.sculpt.start == "2.5s" and cfg.sculpt.end == 40.0
    assert span_frame(cfg.sculpt.start, 24.0) == pytest.approx(60.0)      # the clip's own rate, not 30
    assert cfg.render.shadows is False and cfg.sculpt.formats == ("stl", "glb")
    assert cfg.track.detector.person == 2 and cfg.fit.device == "cpu"
    assert cfg.track.overlay is False                  # run never writes the overlay


def test_seed_hmm_is_a_preset_the_options_refine():
    args = cli.build_parser().parse_args(["track", "v.mp4", "-o", "w", "--seed-hmm", "--sigma", "5"])
    cfg = cli.config_from(args)
    assert cfg.temporal == dataclasses.replace(TemporalConfig.seed(), sigma_px=5.0)


def test_iters2_zero_skips_stage2():
    cfg = cli.config_from(cli.build_parser().parse_args(["fit", "w", "--iters2", "0"]))
    assert cfg.stage2 is False and cfg.stage2_iters == 0


def test_configs_are_frozen_and_checked_at_entry():
    with pytest.raises(dataclasses.FrozenInstanceError):
        FitConfig().device = "cpu"
    for make, text in ((lambda: RenderConfig(transparency=0.9), "outside 0-0.8"),
                       (lambda: RenderConfig(outputs=("still", "movie")), "unknown output 'movie'"),
                       (lambda: SculptConfig(formats=("stl", "dwg")), "unknown format 'dwg'"),
                       (lambda: SculptConfig(end="soon"), "neither a frame number nor seconds"),
                       (lambda: FitConfig(device="tpu"), "choose cpu, cuda or auto"),
                       (lambda: TemporalConfig(smoothing="kalman"), "choose forward")):
        with pytest.raises(MosculpError, match=text):
            make()


def test_every_config_field_has_a_docstring():
    from mosculp.web.config import ServeConfig
    for cls in (TrackConfig, TemporalConfig, FitConfig, SculptConfig, RenderConfig, RunConfig, BatchConfig,
                ServeConfig):
        docs = field_docs(cls)
        missing = [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)]
        assert not missing, (cls.__name__, missing)
