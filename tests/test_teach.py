"""Teaching by a person: input devices, the live session, checkpoints and resume (headless).

Events are posted to pygame's queue as a person's keyboard or gamepad would
produce them; SDL's dummy video driver and MuJoCo's OSMesa backend (set in
conftest.py) stand in for a display.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pygame
import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from torchrl_coach.runs.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from torchrl_coach.teachers.human import (
    KUKA_KEYS,
    METAWORLD_KEYS,
    GamepadTeacher,
    KeyboardTeacher,
    default_gamepad_map,
)
from torchrl_coach.teaching.build import build_session
from torchrl_coach.teaching.script import ScriptedEvents
from torchrl_coach.teaching.snapshots import CHECKPOINT_NAME

ROOT = Path(__file__).resolve().parents[1]


def key(kind: int, name: str) -> pygame.event.Event:
    return pygame.event.Event(kind, key=getattr(pygame, f"K_{name}"))


def down(name: str) -> pygame.event.Event:
    return key(pygame.KEYDOWN, name)


def up(name: str) -> pygame.event.Event:
    return key(pygame.KEYUP, name)


def axis(value: float, number: int = 0, pad: int = 0) -> pygame.event.Event:
    return pygame.event.Event(pygame.JOYAXISMOTION, axis=number, value=value, instance_id=pad)


FAST = {
    "realtime": "false",
    "view.show_scene": "false",
    "eval_interval": "1000000",  # no evaluation episodes
    "checkpoint_every_s": "1000",
}


def make_cfg(*overrides: str):
    """The teach recipe's config as the command line would make it, for a fast scripted run."""
    values = dict(FAST)
    for item in overrides:
        name, value = item.split("=", 1)
        values[name] = value
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("teach", overrides=[f"{k}={v}" for k, v in values.items()])


class Recorder:
    """``on_step`` hook: every step the updater saw, with its feedback."""

    def __init__(self) -> None:
        self.feedback: list[torch.Tensor] = []
        self.corrected: list[bool] = []

    def __call__(self, session, transition, info) -> None:
        self.feedback.append(transition["next", "feedback"].clone())
        self.corrected.append(bool(info["corrected"]))


# ============================================================== input -> feedback ======
def test_keys_become_signs_per_dimension() -> None:
    teacher = KeyboardTeacher(KUKA_KEYS, action_dim=2)
    step = TensorDict(action=torch.zeros(2))
    assert teacher.latch().tolist() == [0, 0]
    teacher.handle_event(down("LEFT"))
    assert teacher.latch().tolist() == [1, 0]
    assert teacher(step).tolist() == [1, 0]
    teacher.handle_event(down("w"))  # held keys add up across dimensions
    assert teacher.latch().tolist() == [1, -1]
    teacher.handle_event(down("d"))  # opposite keys on one dimension cancel...
    assert teacher.latch().tolist() == [1, -1]  # ...LEFT was alone earlier in this frame
    assert teacher.latch().tolist() == [0, -1]
    for name in ("LEFT", "d", "w"):
        teacher.handle_event(up(name))
    assert teacher.latch().tolist() == [-1, -1]  # d alone once LEFT was up; w until its release
    assert teacher.latch().tolist() == [0, 0]
    # A tap pressed and released within one frame still corrects that frame only.
    teacher.handle_event(down("s"))
    teacher.handle_event(up("s"))
    assert teacher.latch().tolist() == [0, 1]
    assert teacher.latch().tolist() == [0, 0]
    # A step nobody latched a frame for gets no correction, and one frame answers one step.
    assert teacher(step).tolist() == [0, 0]
    teacher.handle_event(down("UP"))
    teacher.latch()
    assert teacher(step).tolist() == [0, -1]
    assert teacher(step).tolist() == [0, 0]
    assert teacher.corrected_steps == 2 and teacher.steps_seen == 4
    # Keys of no binding are not the teacher's.
    assert not teacher.handle_event(down("SPACE"))


def test_metaworld_keys_cover_height_and_gripper() -> None:
    teacher = KeyboardTeacher(METAWORLD_KEYS, action_dim=4)
    expected = {
        "RIGHT": [1, 0, 0, 0],
        "a": [-1, 0, 0, 0],
        "UP": [0, 1, 0, 0],
        "s": [0, -1, 0, 0],
        "r": [0, 0, 1, 0],
        "f": [0, 0, -1, 0],
        "e": [0, 0, 0, 1],
        "q": [0, 0, 0, -1],
    }
    for name, h in expected.items():
        teacher.handle_event(down(name))
        assert teacher.latch().tolist() == h, name
        teacher.handle_event(up(name))
        teacher.latch()
    with pytest.raises(ValueError, match="outside the 2 action dimensions"):
        KeyboardTeacher(METAWORLD_KEYS, action_dim=2)


def test_stick_past_dead_zone_and_hat_give_signs() -> None:
    teacher = GamepadTeacher(**default_gamepad_map("kuka"), action_dim=2, dead_zone=0.25)
    assert not teacher.connected
    teacher.handle_event(axis(0.9))
    assert teacher.latch().tolist() == [0, 0]  # no pad connected: ignored
    teacher.connect(3, "pad")
    teacher.handle_event(axis(0.2, pad=3))  # inside the dead zone
    assert teacher.latch().tolist() == [0, 0]
    teacher.handle_event(axis(0.3, pad=3))  # past it: only the sign counts (screen-right = -x)
    assert teacher.latch().tolist() == [-1, 0]
    teacher.handle_event(axis(-1.0, number=1, pad=3))  # stick up: away from the viewer, -y
    assert teacher.latch().tolist() == [-1, -1]
    teacher.handle_event(axis(0.5, pad=4))  # another pad's events do not count
    assert teacher.latch().tolist() == [-1, -1]
    teacher.handle_event(axis(0.0, pad=3))
    teacher.handle_event(axis(0.0, number=1, pad=3))
    assert teacher.latch().tolist() == [-1, -1]  # the frame of the release still counts
    assert teacher.latch().tolist() == [0, 0]
    hat = pygame.event.Event(pygame.JOYHATMOTION, hat=0, value=(1, -1), instance_id=3)
    teacher.handle_event(hat)  # d-pad right and down: -x, +y
    assert teacher.latch().tolist() == [-1, 1]
    teacher.disconnect()
    assert teacher.latch().tolist() == [0, 0]  # an unplugged pad holds nothing


# ================================================================= live sessions ======
def test_scripted_keys_land_on_the_right_steps_fill_the_buffer_and_train(tmp_path) -> None:
    script = ScriptedEvents(
        {
            3: [down("LEFT")],
            6: [up("LEFT")],
            10: [down("s")],
            11: [down("UP")],
            13: [up("s")],
            14: [up("UP")],
        }
    )
    recorder = Recorder()
    session = build_session(
        make_cfg("total_steps=30"), tmp_path, event_script=script, on_step=recorder
    )
    before = [p.detach().clone() for p in session.run.policy.parameters()]
    result = session.run_loop()
    assert result["reason"] == "max_steps" and result["step"] == 30
    h = torch.stack(recorder.feedback)
    expected = torch.zeros(30, 2)
    expected[3:7, 0] = 1  # LEFT held from frame 3, released during frame 6
    expected[10:12, 1] = 1  # DOWN (+y); UP joins during frame 11, where DOWN was alone first
    expected[12, 1] = 0  # DOWN and UP held together all frame: they cancel
    expected[13:15, 1] = -1  # UP (-y) alone once DOWN is released, until released at 14
    assert torch.equal(h, expected)
    corrected = expected.ne(0).any(-1)
    assert recorder.corrected == corrected.tolist()
    buffer = session.run.buffer
    assert len(buffer) == int(corrected.sum()) == session.run.updater.counts["corrections"] == 8
    assert torch.equal(buffer[:]["feedback"], expected[corrected])
    assert session.teacher.corrected_steps == 8 and session.teacher.steps_seen == 30
    after = list(session.run.policy.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(before, after))
    # The buffer lives in TorchRL's memory-mapped storage under the run folder.
    assert len(list((tmp_path / "buffer").glob("live-*/feedback.memmap"))) == 1
    assert (tmp_path / CHECKPOINT_NAME).is_file()


def test_feedback_delay_attributes_presses_to_earlier_frames(tmp_path) -> None:
    # Episodes of 8 steps: the delay also has to carry across an episode's end.
    script = ScriptedEvents({3: [down("LEFT")], 5: [up("LEFT")], 9: [down("a")], 10: [up("a")]})
    recorder = Recorder()
    cfg = make_cfg("total_steps=16", "feedback_delay_steps=2", "env.max_episode_steps=8")
    session = build_session(cfg, tmp_path, event_script=script, on_step=recorder)
    session.run_loop()
    h = torch.stack(recorder.feedback)
    assert h.shape == (16, 2) and h[:, 1].abs().sum() == 0
    expected = torch.zeros(16)
    expected[1:4] = 1  # LEFT during frames 3 to 5 corrects steps 1 to 3
    # Episode 2 starts at step 8. Frames 8 and 9 (its first two) answer what was shown
    # before it (the first episode's final frame, kept up 2 more frame periods whose input
    # went to steps 6 and 7): the press at frame 9 is dropped, frame 10 corrects step 8.
    expected[8] = 1
    assert torch.equal(h[:, 0], expected)
    assert session.state.episodes == 2 and session.run.updater.t == 16


def test_pause_stops_stepping_and_restart_ends_the_episode(tmp_path) -> None:
    steps_while_paused: list[int] = []
    scripted = ScriptedEvents({5: [down("SPACE")], 12: [down("BACKSPACE")]})

    def script(session) -> None:
        scripted(session)
        if session.paused:
            steps_while_paused.append(session.step)
            if session.paused_passes == 25:
                pygame.event.post(down("SPACE"))

    recorder = Recorder()
    session = build_session(
        make_cfg("total_steps=20"), tmp_path, event_script=script, on_step=recorder
    )
    result = session.run_loop()
    assert len(steps_while_paused) == 25 and set(steps_while_paused) == {5}
    assert result["step"] == 20 and len(recorder.feedback) == 20
    assert session.state.history[0]["outcome"] == "restarted"
    assert session.state.history[0]["length"] == 12


def test_metaworld_session_corrects_height_and_gripper_and_evaluates(tmp_path) -> None:
    script = ScriptedEvents({2: [down("r")], 3: [up("r")], 6: [down("e"), up("e")]})
    eval_frames: list[int] = []

    def with_eval_taps(session) -> None:
        script(session)
        if session.mode == "eval":  # a person pressing during an evaluation changes nothing
            eval_frames.append(session.step)
            pygame.event.post(down("q"))
            pygame.event.post(up("q"))

    recorder = Recorder()
    cfg = make_cfg(
        "env=plate_slide",
        "error_magnitude=0.1",
        "env.max_episode_steps=5",
        "eval_interval=1",
        "total_steps=10",
    )
    session = build_session(cfg, tmp_path, event_script=with_eval_taps, on_step=recorder)
    session.run_loop()
    h = torch.stack(recorder.feedback)
    expected = torch.zeros(10, 4)
    expected[2:4, 2] = 1  # R: up
    expected[6, 3] = 1  # E: close the gripper (a tap within one frame)
    assert torch.equal(h, expected)
    # One evaluation episode after episode 1 (the one due after episode 2 is cut by total_steps).
    assert session.state.evaluations == 1 and session.state.last_eval_success == 0.0
    # Its first frame and 5 steps, then the first frame of the next evaluation as the session ends.
    assert eval_frames == [5] * 6 + [10]
    assert session.run.updater.t == 10 and session.teacher.steps_seen == 10


def test_realtime_pacing_holds_each_frame_for_dt_over_speed(tmp_path) -> None:
    shown: list[float] = []
    scripted = ScriptedEvents({0: [down("LEFT"), down("EQUALS")]})  # correct every step

    def script(session) -> None:
        scripted(session)
        shown.append(time.monotonic())

    cfg = make_cfg("realtime=true", "speed=1", "total_steps=50")
    session = build_session(cfg, tmp_path, event_script=script)
    session.run_loop()
    assert session.speed == pytest.approx(1.25)  # "=" made it 1.25 times faster
    period = 0.05 / 1.25  # the KUKA control period at speed 1.25: 40 ms per frame
    intervals = np.diff(shown[1:])  # from the first frame at the new speed
    assert len(intervals) == 49 and intervals.min() >= period / 2
    # Real time on average, never faster. Learning (BD-COACH's updates on a correction at
    # every step, batch updates from step 20 on) runs while a frame is on screen and
    # does not hold the frames up, unless a frame's work (step, render, update) takes
    # longer than the period itself: then that frame stays up as long as its work takes.
    # The upper bound is relative to the work measured in this run, so a busy machine,
    # where an update can outlast a 40 ms frame, fails the test only if the pacing adds
    # more than 3 ms a frame on top of the work.
    work = np.asarray(session.timings["frame"][-len(intervals) :])
    allowed = np.maximum(period, work[25:]).mean() + 0.003
    assert period - 0.001 <= intervals[25:].mean() <= allowed, (intervals.mean(), work.mean())
    assert session.run.updater.counts["corrections"] == 50
    assert session.run.updater.counts["human_model"] == 31


class FakePad:
    """What pygame.joystick.Joystick gives, for a pad the dummy driver cannot have."""

    def __init__(self, device_index: int) -> None:
        self.device_index = device_index

    def init(self) -> None:
        pass

    def get_instance_id(self) -> int:
        return 40 + self.device_index

    def get_name(self) -> str:
        return f"fake pad {self.device_index}"


def test_gamepad_unplug_pauses_and_plugging_back_resumes(tmp_path) -> None:
    added = pygame.event.Event(pygame.JOYDEVICEADDED, device_index=0)
    removed = pygame.event.Event(pygame.JOYDEVICEREMOVED, instance_id=40)
    scripted = ScriptedEvents({0: [added], 3: [axis(0.9, pad=40)], 6: [removed]})
    log: list[tuple[int, bool, str]] = []

    def script(session) -> None:
        scripted(session)
        if not session.teacher.connected:
            log.append((session.step, session.teacher.connected, session.message))
            if session.step == 6 and sum(s == 6 for s, _, _ in log) == 30:
                pygame.event.post(added)

    recorder = Recorder()
    session = build_session(
        make_cfg("teacher=gamepad", "total_steps=12"),
        tmp_path,
        event_script=script,
        on_step=recorder,
        joystick_factory=FakePad,
    )
    result = session.run_loop()
    assert result["step"] == 12
    # Before the pad was found the session waited at step 0; unplugged at step 6 it waited.
    assert {s for s, _, _ in log} == {0, 6}
    assert sum(s == 6 for s, _, _ in log) == 30
    assert any("unplugged" in m for s, _, m in log if s == 6)
    h = torch.stack(recorder.feedback)
    expected = torch.zeros(12, 2)
    expected[3:6, 0] = -1  # stick right (screen-right is -x) from step 3 until the unplug
    assert torch.equal(h, expected)  # after plugging back nothing is held any more
    assert session.teacher.connected and session.teacher.instance_id == 40


def test_window_shows_the_scene_and_the_display(tmp_path) -> None:
    shot = tmp_path / "window.png"
    cfg = make_cfg(
        "total_steps=3",
        "view.show_scene=true",
        "view.render_size=[240,320]",
        f"view.screenshot={shot}",
    )
    session = build_session(cfg, tmp_path, event_script=ScriptedEvents({1: [down("LEFT")]}))
    session.run_loop()  # saves the window as it ends
    frame = session._render()  # the scene now: the window's last frame
    image = np.asarray(pygame.surfarray.array3d(pygame.image.load(str(shot)))).transpose(1, 0, 2)
    h, w = frame.shape[:2]
    assert image.shape[1] > w and image.shape[0] >= h
    # The scene part is the MuJoCo render, pixel for pixel, and it is not a blank frame.
    assert np.array_equal(image[:h, :w], frame)
    assert frame.std() > 20 and len(np.unique(frame.reshape(-1, 3), axis=0)) > 500
    # The panel holds text: bright glyph pixels on the dark background.
    panel = image[:, w:]
    assert (panel.max(-1) > 200).sum() > 2000
    assert (panel.max(-1) < 60).mean() > 0.5


# ============================================================ checkpoints, resume ======
def _teach_cmd(run_dir: Path, *overrides: str) -> list[str]:
    return [
        sys.executable,
        str(ROOT / "recipes" / "teach.py"),
        f"hydra.run.dir={run_dir}",
        "realtime=false",
        "view.show_scene=false",
        "eval_interval=3",
        "env.max_episode_steps=60",
        *overrides,
    ]


def _write_script(path: Path, steps: int) -> Path:
    """Corrections on most steps, in both dimensions, with taps and holds."""
    events = []
    for start in range(0, steps, 10):
        events += [
            {"step": start, "type": "keydown", "key": "LEFT"},
            {"step": start + 4, "type": "keyup", "key": "LEFT"},
            {"step": start + 5, "type": "keydown", "key": "w"},
            {"step": start + 8, "type": "keyup", "key": "w"},
        ]
    path.write_text(json.dumps({"events": events}))
    return path


def _wait_for_checkpoints(path: Path, proc: subprocess.Popen, count: int, timeout: float) -> None:
    # timeout only bounds a hang: start-up (imports, MuJoCo) takes longer on a busy machine
    seen, last = 0, None
    deadline = time.monotonic() + timeout
    while seen < count:
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert time.monotonic() < deadline, "no checkpoint written in time"
        if path.is_file() and path.stat().st_mtime_ns != last:
            seen, last = seen + 1, path.stat().st_mtime_ns
        time.sleep(0.05)


def test_sigkill_then_resume_keeps_every_correction_up_to_the_checkpoint(tmp_path) -> None:
    run_dir, script = tmp_path / "run", _write_script(tmp_path / "script.json", 100_000)
    env = {**os.environ, "WANDB_MODE": "offline"}
    args = [f"script={script}", "checkpoint_every_s=0.4"]
    proc = subprocess.Popen(
        _teach_cmd(run_dir, *args),
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for_checkpoints(run_dir / CHECKPOINT_NAME, proc, count=4, timeout=300)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    payload, meta = load_checkpoint(run_dir / CHECKPOINT_NAME)
    assert meta["task"] == "kuka-push-box" and meta["session"] == "teaching-session"
    saved_step = payload["session"]["step"]
    saved_corrections = payload["updater"]["counts"]["corrections"]
    assert saved_step > 0 and saved_corrections > 0 and payload["updater"]["t"] == saved_step

    # What the killed session had at its last checkpoint, replayed without interruption.
    cfg = make_cfg(
        f"total_steps={saved_step}",
        "eval_interval=3",
        "env.max_episode_steps=60",
        f"script={script}",
    )
    reference = build_session(cfg, tmp_path / "reference")
    reference.run_loop()
    expected = reference.run.buffer[:]
    assert len(expected) == saved_corrections
    ref_episodes = reference.state.episodes
    # an episode the killed session ended past its checkpoint: the resumed one drops it
    index_csv = run_dir / "logs/scalars/episode/index.csv"
    with index_csv.open("a") as f:
        f.write(f"{saved_step + 1},999.0\n")

    resumed = subprocess.run(
        _teach_cmd(run_dir, *args, f"resume={run_dir}", f"total_steps={saved_step + 25}"),
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"resuming {run_dir}: step {saved_step}" in resumed.stdout
    payload, _ = load_checkpoint(run_dir / CHECKPOINT_NAME)
    assert payload["session"]["step"] == saved_step + 25
    assert payload["updater"]["t"] == saved_step + 25
    assert payload["session"]["resumes"] == 1
    assert payload["session"]["episodes"] >= ref_episodes
    indices = [float(line.split(",")[1]) for line in index_csv.read_text().splitlines()]
    assert 999.0 not in indices and indices == sorted(set(indices))  # each episode once
    counts = payload["updater"]["counts"]
    assert counts["corrections"] > saved_corrections  # the script corrects most steps
    session = build_session(
        make_cfg(f"resume={run_dir}", "eval_interval=3", "env.max_episode_steps=60"),
        run_dir,
    )
    stored = session.run.buffer[:]
    assert len(stored) == counts["corrections"]
    for k in ("observation", "action", "feedback"):
        assert torch.equal(stored[k][:saved_corrections], expected[k]), k
    assert session.teacher.steps_seen == saved_step + 25
    # Exactly one buffer snapshot is left: the one the checkpoint names.
    snapshots = sorted(p.name for p in (run_dir / "buffer").glob("snapshot-*"))
    assert snapshots == [payload["buffer_snapshot"]]


def test_sigterm_saves_and_exits_cleanly(tmp_path) -> None:
    run_dir, script = tmp_path / "run", _write_script(tmp_path / "script.json", 100_000)
    proc = subprocess.Popen(
        _teach_cmd(run_dir, f"script={script}", "checkpoint_every_s=0.5"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    _wait_for_checkpoints(run_dir / CHECKPOINT_NAME, proc, count=1, timeout=300)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err[-3000:]
    assert "session ended (SIGTERM)" in out
    payload, _ = load_checkpoint(run_dir / CHECKPOINT_NAME)
    assert payload["reason"] == "SIGTERM"
    assert (run_dir / "models.pt").is_file()


@pytest.fixture(scope="module")
def saved_session(tmp_path_factory):
    """A short session's run folder (KUKA push-box, a few corrections)."""
    run_dir = tmp_path_factory.mktemp("saved")
    script = ScriptedEvents({1: [down("LEFT")], 4: [up("LEFT")]})
    build_session(make_cfg("total_steps=6"), run_dir, event_script=script).run_loop()
    return run_dir


def test_corrupt_checkpoint_is_refused(saved_session, tmp_path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    data = (saved_session / CHECKPOINT_NAME).read_bytes()
    (run_dir / CHECKPOINT_NAME).write_bytes(data[: len(data) // 2])  # half-written
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        build_session(make_cfg(f"resume={run_dir}"), run_dir)
    (run_dir / CHECKPOINT_NAME).write_bytes(b"\x00garbage" * 100)
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        build_session(make_cfg(f"resume={run_dir}"), run_dir)


def test_foreign_checkpoint_is_refused(saved_session, tmp_path) -> None:
    # Another task with other dimensions (Meta-World, 4 actions) ...
    with pytest.raises(CheckpointError, match="task='kuka-push-box'.*task='plate-slide'"):
        build_session(make_cfg(f"resume={saved_session}", "env=plate_slide"), saved_session)
    # ... the other KUKA task, the other method, another buffer size.
    for override, name in (
        ("env=kuka_park_box", "task"),
        ("method=d_coach", "method"),
        ("buffer_size=500", "buffer_size"),
    ):
        with pytest.raises(CheckpointError, match=f"{name}=") as info:
            build_session(make_cfg(f"resume={saved_session}", override), saved_session)
        assert "config.yaml" in str(info.value)
    # A training run's checkpoint (same task and networks) is not a teaching session's.
    run_dir = tmp_path / "train"
    payload, meta = load_checkpoint(saved_session / CHECKPOINT_NAME)
    meta = {k: v for k, v in meta.items() if k not in ("session", "buffer_size")}
    save_checkpoint(run_dir / CHECKPOINT_NAME, payload, meta)
    with pytest.raises(CheckpointError, match="session="):
        build_session(make_cfg(f"resume={run_dir}"), run_dir)
    # The matching configuration resumes.
    session = build_session(make_cfg(f"resume={saved_session}"), saved_session)
    assert session.step == 6 and len(session.run.buffer) == 4


def test_crafted_teaching_checkpoint_and_buffer_are_refused(saved_session, tmp_path) -> None:
    import pickle
    import shutil

    from test_checkpoint import Payload, assert_armed, craft

    marker = tmp_path / "ran"
    _, meta = load_checkpoint(saved_session / CHECKPOINT_NAME)
    run_dir = tmp_path / "crafted"
    path = craft(run_dir / CHECKPOINT_NAME, meta, marker)
    assert_armed(path, marker)
    with pytest.raises(CheckpointError, match="refusing to load .*could run code"):
        build_session(make_cfg(f"resume={run_dir}"), run_dir)
    assert not marker.exists()
    # The checkpoint is genuine, the buffer snapshot it names holds a pickle that runs code:
    # TorchRL's loads unpickles prefetch.pkl, TensorDict reads *.pkl sidecars.
    payload, _ = load_checkpoint(saved_session / CHECKPOINT_NAME)
    for pickle_name in ("prefetch.pkl", "storage/observation/pickle.pkl"):
        run_dir = tmp_path / pickle_name.replace("/", "_")
        shutil.copytree(saved_session, run_dir)
        snapshot = run_dir / "buffer" / payload["buffer_snapshot"]
        (snapshot / pickle_name).parent.mkdir(parents=True, exist_ok=True)
        (snapshot / pickle_name).write_bytes(pickle.dumps(Payload(marker)))
        with pytest.raises(CheckpointError, match=r"refusing to load the buffer .*could run code"):
            build_session(make_cfg(f"resume={run_dir}"), run_dir)
        assert not marker.exists()


@pytest.mark.parametrize(
    "override, message",
    [
        ("speed=0", "speed=0"),
        ("checkpoint_every_s=abc", "checkpoint_every_s='abc'"),
        ("feedback_delay_steps=-1", "feedback_delay_steps=-1"),
        ("max_wall_s=0", "max_wall_s=0"),
        ("realtime=sometimes", "realtime='sometimes'"),
        ("view.show_scene=2", "view.show_scene=2"),
        ("view.render_size=[0,640]", "view.render_size=[0, 640]"),
        ("teacher.kind=mouse", "teacher='mouse'"),
        ("teacher=gamepad teacher.dead_zone=1.0", "teacher.dead_zone=1.0"),
        ("eval_interval=-1", "eval_interval=-1"),
        ("error_magnitude=[0.5,0.5,0.5]", "3 values for 2 action dimensions"),
        ("seed=abc", "seed='abc'"),
        ("script=/nonexistent.json", "script=/nonexistent.json"),
        ("resume=/nonexistent", "resume=/nonexistent: no checkpoint.pt"),
    ],
)
def test_each_teach_setting_is_checked(override: str, message: str) -> None:
    from torchrl_coach.teaching.build import validate_teach_config

    cfg = make_cfg(*override.split())
    with pytest.raises(ValueError, match=re.escape(message)):
        validate_teach_config(cfg)
