"""A platform scenario's outputs (docs/platform.md "The cockpit in a run", docs/reports.md): the
cockpit's scores in the run's result and verdict, the DOF table `rig run` prints, summary.json, the
JUnit properties and failures, the HTML cockpit table, fig_pose.png and the MCAP's /platform/pose and
/platform/scene. The run folder is made without a bus from the one-process simulation
(rig.report.synth), as the other report tests do."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from plant_py import platform as pf
from rig.inputs.case import load_case
from rig.record.mcapfile import POSE_KEYS, read_topics
from rig.report.data import load_run
from rig.report.figures import write_figures
from rig.report.html import write_html
from rig.report.junit import junit_tree
from rig.report.suite import case_from_rundata, cases_from_results, failure_lines

# the cockpit's scoring tests and their helpers are in test_score_platform.py (mutmut's selection)
from tests.unit.test_score_platform import HEAVE_PITCH, REPO, _counts_following, _result  # noqa: E402


def test_junit_and_html_carry_the_cockpit(tmp_path: Path) -> None:
    c, data = _counts_following(HEAVE_PITCH, pitch_off_deg=5.0)
    cases = cases_from_results([_result(c, data)])
    assert any(ln.startswith("cockpit: pitch pose error") for ln in failure_lines(cases[0]))
    root = junit_tree(cases)
    props = {p.get("name"): p.get("value") for p in root.iter("property")}
    assert props["dof.heave.delay_ms"] == "40.0" and props["dof.pitch.passed"] == "False"
    assert props["platform.bound.angle_err_deg"] == "4.6" and props["dof.roll.R_w"] == "nan"
    assert float(props["dof.pitch.err_max_deg"]) > 4.6
    fail = next(root.iter("failure"))
    assert "cockpit: pitch pose error" in (fail.get("message") or "")
    import xmlschema

    from rig.report.junit import write_junit

    xmlschema.XMLSchema(str(REPO / "tests" / "data" / "junit.xsd")).validate(
        str(write_junit(cases, Path(tmp_path) / "junit.xml")))


def test_html_cockpit_table(tmp_path: Path) -> None:
    c, data = _counts_following(HEAVE_PITCH, pitch_off_deg=5.0)
    cases = cases_from_results([_result(c, data)])
    cases[0]["run_dir"] = ""
    html = write_html(cases, tmp_path / "report.html").read_text()
    assert 'class="platform" data-passed="False"' in html
    assert html.count("data-dof=") == 4
    row = html.split('data-dof="pitch"')[1].split("</tr>")[0]
    assert "FAIL" in row and "pitch pose error" in row
    assert 'data-dof="heave"' in html and "heave error 62.1 mm" in html


@pytest.fixture(scope="module")
def platform_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from rig.report.synth import make_run

    return make_run(HEAVE_PITCH, tmp_path_factory.mktemp("runs") / "platform_heave_pitch")


def test_the_mcap_has_the_pose_and_the_scene(platform_run: Path) -> None:
    topics = read_topics(platform_run / "recording.mcap")
    poses, scenes = topics["/platform/pose"], topics["/platform/scene"]
    c = load_case(HEAVE_PITCH)
    assert len(poses) == len(scenes) == c.cycles
    assert all(list(m) == list(POSE_KEYS) for m in poses)
    assert [m["k"] for m in poses] == list(range(1, c.cycles + 1))
    summ = json.loads((platform_run / "summary.json").read_text())
    rd = load_run(platform_run)
    assert rd.cockpit is not None and rd.cockpit.q is not None
    q = np.array([[m["heave_mm"] / 1e3] + [math.radians(m[f"{d}_deg"]) for d in ("roll", "pitch", "yaw")]
                  for m in poses])
    assert np.max(np.abs(q - rd.cockpit.q)) < 1e-6  # the recording's pose is the scored one
    ref = np.array([m["heave_ref_mm"] for m in poses])
    assert np.max(ref) == pytest.approx(150.0, abs=0.5)  # the 50 % heave cue's peak
    assert summ["platform"]["dofs"][0]["err_max"] == pytest.approx(rd.cockpit.dofs[0].err_max, abs=1e-6)
    # the scene: the cockpit box turned by the measured attitude, the jacks' ends on the attachments
    k = int(np.argmin(q[:, 2]))
    ent = {e["id"]: e for e in scenes[k]["entities"]}
    o = ent["cockpit"]["cubes"][0]["pose"]["orientation"]
    x, y, z, w = o["x"], o["y"], o["z"], o["w"]
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    assert pitch == pytest.approx(q[k, 2], abs=1e-6)
    g = load_case(HEAVE_PITCH).scenario.platform.geometry  # type: ignore[union-attr]
    pts = ent["jacks"]["lines"][0]["points"]
    p, r, _, _ = pf.cockpit_frame(g, q[k])
    top = p + r @ g.cockpit_m[1]
    assert [pts[3][a] for a in "xyz"] == pytest.approx(list(top), abs=1e-6)


def test_a_run_of_another_scenario_has_no_platform_topics(synthetic_runs: dict[str, Path]) -> None:
    topics = read_topics(synthetic_runs["nominal_wr1"] / "recording.mcap")
    assert not [t for t in topics if t.startswith("/platform")]
    assert "platform" not in json.loads((synthetic_runs["nominal_wr1"] / "summary.json").read_text())


def test_a_platform_recording_without_a_usable_scenario_says_why(platform_run: Path, tmp_path: Path) -> None:
    from rig.record.mcapfile import read_metadata, write_mcap
    from rig.report.data import read_frames

    frames, _meta, _src, _notes = read_frames(platform_run)
    meta = read_metadata(platform_run / "recording.mcap")
    meta["scenario"]["text"] = meta["scenario"]["text"].replace('dof = "pitch"', 'dof = "sway"')
    write_mcap(tmp_path / "r.mcap", frames, meta)
    topics = read_topics(tmp_path / "r.mcap")
    assert "/platform/pose" not in topics and len(topics["/can"]) == len(frames)
    assert any(m["name"] == "platform" and "unknown DOF 'sway'" in m["message"] for m in topics["/log"])


def test_the_pose_figure_and_the_report_of_the_folder(platform_run: Path) -> None:
    rd = load_run(platform_run)
    files = write_figures(rd, platform_run)
    assert platform_run / "fig_pose.png" in files and len(files) == 5
    assert (platform_run / "fig_pose.png").stat().st_size > 10_000
    case = case_from_rundata(rd)
    assert case["passed"] and [d["dof"] for d in case["platform"]["dofs"]] == list(pf.DOF)


def test_the_scene_quaternion_is_the_attitude() -> None:
    """Every sign of the cockpit's quaternion (rig.record.pose): back to R for random attitudes."""
    from rig.record.pose import _quat

    rng = np.random.default_rng(3)
    for phi, theta, psi in rng.uniform(-0.5, 0.5, (50, 3)):
        r = pf.cockpit_frame(load_case(HEAVE_PITCH).scenario.platform.geometry,  # type: ignore[union-attr]
                             [0.0, phi, theta, psi])[1]
        o = _quat(r)
        x, y, z, w = o["x"], o["y"], o["z"], o["w"]
        back = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        assert np.max(np.abs(back - r)) < 1e-9


@pytest.mark.parametrize("body, match", [
    # heave 100 % with a 100 % nose-down pitch: a front jack beyond its stroke
    ('[[platform.cue]]\ndof = "heave"\nfraction = 1.0\n[[platform.cue]]\ndof = "pitch"\nfraction = 1.0\n',
     r"platform.cue: at t = [0-9.]+ s: pose \(.*\): jack [1-4] \(.*\) needs .* mm beyond its"),
    # 30 mm of heave in 2 ms: 3 m/s at the t = 1 s sample, beyond the bus's +-400 rad/s of motor
    ('pose_csv = "fast.csv"\n',
     r"fast.csv: at t = [0-9.]+ s: jack [1-4] \(.*\) needs .* beyond the bus range"),
])
def test_rig_run_refuses_jack_references_out_of_range_before_any_process(tmp_path: Path, body: str,
                                                                        match: str) -> None:
    """A cue whose jack references leave the travel or the bus range: exit 2, the message names the
    file, the time and the jack, and nothing started (no VM boot, no run folder)."""
    import re
    import subprocess
    import sys

    (tmp_path / "fast.csv").write_text("time_s,heave_mm,roll_deg,pitch_deg,yaw_deg\n0,0,0,0,0\n1,0,0,0,0\n"
                                       "1.002,30,0,0,0\n3,30,0,0,0\n")
    scn = tmp_path / "bad_cue.toml"
    scn.write_text(f'name = "bad_cue"\ncontroller = "{REPO / "controller_c" / "config" / "memo.ini"}"\n'
                   f"[platform]\n{body}")
    out = tmp_path / "runs"
    # --no-vm: were the case to load, the run would stop at the missing SocketCAN (exit 1), not boot
    r = subprocess.run([sys.executable, "-m", "rig.cli", "run", "--no-vm", "--out", str(out), str(scn)],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2, r.stderr
    assert re.search(match, r.stderr), r.stderr
    assert str(scn) in r.stderr or "bad_cue" in r.stderr or "fast.csv" in r.stderr
    assert "Traceback" not in r.stderr and "booting" not in r.stderr
    assert not out.exists() or not any(out.iterdir())


def test_a_platform_case_pickles() -> None:
    """rig.suite scores a suite's runs in worker processes (rig.suite.collect.score_folders): a
    platform case crosses the process boundary with its jack references intact."""
    import pickle

    c = load_case(HEAVE_PITCH)
    back = pickle.loads(pickle.dumps(c))
    t = np.arange(c.cycles) * c.dt_s
    for a, b in zip(c.scenario.profiles, back.scenario.profiles, strict=True):
        assert np.array_equal(a.sample(t), b.sample(t)) and np.array_equal(a.accel(t), b.accel(t))


def test_the_platform_layout_names_only_topics_and_fields_of_a_platform_recording(platform_run: Path) -> None:
    """docs/foxglove-platform-layout.json: every plotted path is a topic and field of the recording,
    and its 3D panel shows the foxglove.SceneUpdate topic."""
    from mcap.reader import make_reader

    layout = json.loads((REPO / "docs" / "foxglove-platform-layout.json").read_text())
    topics = read_topics(platform_run / "recording.mcap")
    paths = [p["value"] for cfg in layout["configById"].values() for p in cfg.get("paths", [])]
    assert len(paths) >= 16
    for p in paths:
        topic, _, fld = p.partition(".")
        assert topic in topics and fld in topics[topic][0], p
    scene_topics = layout["configById"]["3D!cockpit"]["topics"]
    assert list(scene_topics) == ["/platform/scene"]
    with open(platform_run / "recording.mcap", "rb") as fh:
        schemas = {c.topic: s.name for s, c, _m in make_reader(fh).iter_messages(topics=["/platform/scene"])}
    assert schemas == {"/platform/scene": "foxglove.SceneUpdate"}


def test_rig_report_of_a_platform_folder_prints_the_dof_table(platform_run: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    from rig.cli import main as rig_main

    assert rig_main(["report", str(platform_run)]) == 0
    out = capsys.readouterr().out.splitlines()
    i = next(i for i, ln in enumerate(out) if ln.startswith("  cockpit (pose from the encoders): pass"))
    assert [ln.split()[0] for ln in out[i + 2: i + 6]] == list(pf.DOF)
