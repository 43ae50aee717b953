"""Disturbances the controller does not know of: a push ([run.push]) and a payload (payload_kg). Checked when
given, applied where they say, measured in the run's record."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vhfi.dynamics.disturbance import PushParams, Pusher
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.inprocess.experiment import run_one
from vhfi.dynamics.plant import Plant
from vhfi.dynamics.run_config import RunConfig
from vhfi.dynamics.run_options import push_from


@pytest.mark.parametrize("fields, match", [
    (dict(fx_n=math.nan), "fx_n"),
    (dict(fz_n=1.0, start_s=0.0105), "start_s"),
    (dict(fz_n=1.0, duration_s=0.0), "never acts"),
    (dict(fy_n=True), "fy_n"),
])  # fmt: skip
def test_a_bad_push_is_refused_naming_its_field(fields, match):
    with pytest.raises(ConfigError, match=match):
        PushParams(**fields)


def test_a_push_must_end_within_the_run_and_act_on_a_frame_of_the_robot():
    with pytest.raises(ConfigError, match="after the run"):
        RunConfig(duration_s=1.0, push=PushParams(fz_n=1.0, start_s=1.0))
    plant = Plant()
    with pytest.raises(ConfigError, match="neither a task frame nor a body"):
        Pusher(PushParams(fz_n=1.0, frame="no_such_frame"), plant.model, plant.data, "FR_FOOT")
    assert push_from("fz_n=20,start_s=0.5") == PushParams(fz_n=20.0, start_s=0.5)


def test_the_push_acts_only_within_its_window_at_the_task_frame():
    plant = Plant()
    push = PushParams(fx_n=5.0, start_s=0.1, duration_s=0.01)
    pusher = Pusher(push, plant.model, plant.data, "FR_FOOT")
    applied = plant.data.xfrc_applied[pusher.body]
    for k, on in ((push.start_tick - 39, False), (push.start_tick + 1, True), (push.end_tick - 39, True),
                  (push.end_tick + 1, False)):  # the chunk starts around the window's edges  # fmt: skip
        pusher.before_chunk(k)
        assert np.array_equal(applied[:3], [5.0, 0.0, 0.0] if on else [0.0, 0.0, 0.0]), k
    pusher.before_chunk(push.start_tick + 1)
    arm = plant.data.site_xpos[pusher.site] - plant.data.xipos[pusher.body]
    assert np.linalg.norm(arm) > 0.01 and np.allclose(applied[3:], np.cross(arm, [5.0, 0.0, 0.0]))


def test_a_push_moves_the_foot_and_the_record_says_how_far_and_how_long_to_recover():
    base = RunConfig(kp=1000.0, duration_s=1.5, settle_s=0.5)
    quiet = run_one(base).record
    pushed = run_one(base.replace(push=PushParams(fx_n=5.0, start_s=1.0, duration_s=0.01))).record
    assert "push_peak_err_mm" not in quiet
    assert pushed["push"]["fx_n"] == 5.0
    assert pushed["push_peak_err_mm"] > 2 * pushed["push_baseline_p95_mm"]  # a 50 mN·s impulse on the foot
    assert 0.0 < pushed["push_recovery_s"] < 0.4
    assert pushed["trajectory_sha256"] != quiet["trajectory_sha256"]


def test_a_payload_is_a_mass_at_the_first_task_frame_of_the_plant_only():
    with pytest.raises(ConfigError, match="payload_kg"):
        RunConfig(payload_kg=-0.1)
    cfg = RunConfig(payload_kg=0.2)
    bare, loaded = Plant.of_run(RunConfig()), Plant.of_run(cfg)
    added = loaded.model.body_mass - bare.model.body_mass
    body = loaded.model.site_bodyid[loaded.model.site("FR_FOOT_site").id]
    assert added[body] == pytest.approx(0.2) and np.count_nonzero(added) == 1  # on the foot's body, nowhere else
    quiet, heavy = run_one(RunConfig(kp=1000.0, duration_s=1.0)).record, run_one(cfg.replace(kp=1000.0, duration_s=1.0)).record
    assert heavy["pos_err_mm"]["p50"] > 3 * quiet["pos_err_mm"]["p50"]  # the ID's model does not know: it sags
