"""rt.config: TOML parsing, unknown keys, wiring by stream name."""

from __future__ import annotations

import pytest

from rt.config import ConfigError, GraphConfig, StageConfig, load_config, parse_config


def test_toml_round(tmp_path) -> None:
    p = tmp_path / "g.toml"
    p.write_text("""
[graph]
transport = "tcp"
seconds = 3
[graph.ports]
boxes = 5601
[stages.capture]
kind = "capture"
params = { source = "synthetic", preset = "upper4" }
[stages.track]
kind = "track"
[stages.box]
kind = "box"
[stages.generator]
kind = "generator"
remote = true
""")
    cfg = load_config(p)
    assert cfg.transport == "tcp" and cfg.seconds == 3 and cfg.ports == {"boxes": 5601}
    assert cfg.stage("capture").params["preset"] == "upper4"
    assert cfg.stage("generator").remote
    producer, inputs = cfg.wiring()
    assert producer["video"] == "capture" and producer["boxes"] == "box"
    assert inputs["track"] == ["video"] and inputs["generator"] == ["boxes"]
    assert inputs["capture"] == []


@pytest.mark.parametrize("data,why", [
    ({"graf": {}}, "unknown top-level"),
    ({"graph": {"transprt": "ipc"}}, "unknown key"),
    ({"graph": {"transport": "udp"}}, "transport"),
    ({"stages": {"x": {"params": {}}}}, "kind"),
    ({"stages": {"x": {"kind": "box", "restrat": True}}}, "unknown key"),
    ({"graph": {"seconds": -1}}, "seconds"),
])
def test_bad_configs_name_the_key(data, why: str) -> None:
    with pytest.raises(ConfigError, match=why):
        parse_config(data)


def test_bad_toml_and_kinds(tmp_path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("[graph\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(p)
    cfg = GraphConfig(stages=[StageConfig("a", "no.such.module:X")])
    with pytest.raises(ConfigError, match="stages.a.kind"):
        cfg.wiring()
    cfg = GraphConfig(stages=[StageConfig("a", "nonsense")])
    with pytest.raises(ConfigError, match="module:Class"):
        cfg.wiring()


def test_two_producers_of_one_stream_are_an_error() -> None:
    cfg = GraphConfig(stages=[StageConfig("b1", "box"), StageConfig("b2", "box")])
    with pytest.raises(ConfigError, match="produced by both"):
        cfg.wiring()


def test_the_standard_track_stage_resamples_unless_a_config_brings_a_box_stage(tmp_path) -> None:
    import argparse

    from rt.graph import graph_config, standard_stages

    stages = standard_stages({"source": "synthetic"}, camera=None, part_names=["a"],
                             generator=True)
    assert [s.name for s in stages] == ["capture", "track", "generator", "publish"]
    assert stages[1].params["skip"] is True and stages[1].params["fps"] == 20.0
    every = standard_stages({"source": "synthetic"}, camera=None, part_names=["a"],
                            generator=False, every_frame=True)
    assert every[1].params["skip"] is False  # --track-every-frame
    producer, _ = graph_config(argparse.Namespace(), stages).wiring()
    assert producer["boxes"] == "track" and producer["boxes_cam"] == "track"
    toml = tmp_path / "g.toml"
    toml.write_text('[stages.box]\nkind = "box"\nparams = { fps = 20.0 }\n')
    cfg = graph_config(argparse.Namespace(config=str(toml)), stages)
    track = cfg.stage("track")
    assert track.kind == "track" and "fps" not in track.params
    assert cfg.wiring()[0]["boxes"] == "box"


def test_a_stream_every_consumer_reads_newest_wins_gets_a_short_sender_queue(tmp_path) -> None:
    from rt.graph import standard_stages
    from rt.runner import StageSpec
    from rt.supervisor import Supervisor, _Child
    from rt.transport import LATEST_HWM

    stages = standard_stages({"source": "synthetic"}, camera=None, part_names=["a"],
                             generator=True, record={"root": str(tmp_path), "name": "n",
                                                     "session": "s"})
    sup = Supervisor(GraphConfig(stages=stages, run_dir=str(tmp_path / "run")))
    sup._plan()
    for s in sup.cfg.stages:
        sup.children[s.name] = _Child(s, s.worker_class().SOURCE)
    specs = {n: sup.spec_for(n) for n in sup.children}
    # video: the track stage and the recorder both read it newest-wins; boxes_cam is read in
    # order by the recorder and observed by the supervisor: the default queue
    assert specs["capture"].out_hwm == {"video": LATEST_HWM}
    assert "boxes_cam" not in specs["track"].out_hwm and "boxes" not in specs["track"].out_hwm
    assert specs["generator"].out_hwm == {}
    again = StageSpec.from_json(specs["capture"].to_json())
    assert again.out_hwm == {"video": LATEST_HWM}
