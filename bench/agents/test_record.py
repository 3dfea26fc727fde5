"""record.py's layout, seeds and --only merge, with a stand-in policy (gymnasium and numpy only,
no torch).

    /work/venvs/rl/bin/python -m pytest bench/agents/test_record.py

Not run by CI (it needs gymnasium). Records tiny Pendulum sets into a temporary folder.
"""

import argparse
import json

import numpy as np
import pytest

import check_recordings
import record
from envs import make_env

SIZES = dict(models=2, runs=2, train_steps=300, reference_steps=100, production_steps=500,
             drift_at=250, jobs=1)
EXTRA = dict(calibration_steps=450, undrifted_runs=2, undrifted_steps=350)


def _stub(obs):
    return np.clip(np.array([2.0 * np.tanh(obs[1] - 0.5 * obs[2])], dtype=np.float32), -2.0, 2.0)


def _reacher_stub(obs):
    return np.clip(np.array([np.tanh(3 * obs[8]), np.tanh(-3 * obs[9])], dtype=np.float32), -1, 1)


@pytest.fixture(autouse=True)
def no_torch(monkeypatch):
    monkeypatch.setitem(record._ACT, "pendulum", _stub)
    monkeypatch.setitem(record._ACT, "reacher", _reacher_stub)
    monkeypatch.setattr(record, "_init_worker", lambda: None)


def _files(d):
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def _check(d, **steps):
    args = argparse.Namespace(train_steps=300, reference_steps=100, production_steps=500,
                              calibration_steps=steps.get("calibration_steps", 450),
                              undrifted_steps=steps.get("undrifted_steps", 350))
    return check_recordings.check_dir(d, args)


def test_standard_set_has_no_new_keys(tmp_path):
    record.record_env("pendulum", "tune", tmp_path, **SIZES)
    man = json.loads((tmp_path / "manifest.json").read_text())
    assert [list(m) for m in man["models"]] == [["seed", "train", "reference", "production"]] * 2
    assert list(man["returns"]) == ["train", "reference", "production_undrifted", "production_drifted"]
    assert not list(tmp_path.rglob("calibration.jsonl")) and not list(tmp_path.rglob("undrifted-*"))
    assert "drift_name" not in man and "drifted_action" not in man
    assert man["drift"] == "gravity g 10.0 -> 10.5"
    assert _check(tmp_path)


def test_extra_kinds_layout_and_seeds(tmp_path):
    record.record_env("pendulum", "holdout", tmp_path, **SIZES, **EXTRA)
    man = json.loads((tmp_path / "manifest.json").read_text())
    for m, entry in enumerate(man["models"]):
        s = 1000 + 100 * m
        assert entry["seed"] == s
        assert list(entry) == ["seed", "train", "reference", "production", "calibration", "undrifted"]
        assert entry["calibration"] == f"model-{m}/calibration.jsonl"
        assert entry["undrifted"] == [f"model-{m}/undrifted-{k}.jsonl" for k in range(2)]
        runs = [(entry["calibration"], s + 2, 450)] + [
            (p, s + 50 + k, 350) for k, p in enumerate(entry["undrifted"])]
        for rel, seed, n in runs:
            lines = (tmp_path / rel).read_text().splitlines()
            assert len(lines) == n
            obs, _ = make_env("pendulum").reset(seed=seed)
            assert json.loads(lines[0])["obs"] == [float(v) for v in obs]
    assert list(man["returns"])[-2:] == ["calibration", "undrifted"]
    # Pendulum's episodes are all 200 steps: 450 steps end 2, each 350-step run ends 1.
    assert len(man["returns"]["calibration"]) == 2 * 2
    assert len(man["returns"]["undrifted"]) == 2 * 2 * 1
    assert _check(tmp_path)


def test_only_merges_into_existing_set(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    record.record_env("pendulum", "tune", one, **SIZES, **EXTRA)
    record.record_env("pendulum", "tune", two, **SIZES)
    before = _files(two)
    record.record_only("pendulum", "tune", two, ["undrifted"], 1, 0, 2, 350)
    record.record_only("pendulum", "tune", two, ["calibration"], 1, 450, 0, 350)
    after = _files(two)
    # The standard files are untouched; the merged set is the one recorded in one go.
    assert {k: v for k, v in after.items() if k in before and k != "manifest.json"} == \
        {k: v for k, v in before.items() if k != "manifest.json"}
    assert after == _files(one)


def test_only_refuses_another_set(tmp_path):
    record.record_env("pendulum", "tune", tmp_path, **SIZES)
    with pytest.raises(SystemExit):
        record.record_only("pendulum", "holdout", tmp_path, ["calibration"], 1, 450, 0, 350)
    with pytest.raises(SystemExit):
        record.record_only("pendulum", "tune", tmp_path / "missing", ["calibration"], 1, 450, 0, 350)


def test_check_catches_a_short_calibration_file(tmp_path, capsys):
    record.record_env("pendulum", "tune", tmp_path, **SIZES, **EXTRA)
    assert not _check(tmp_path, calibration_steps=451)
    assert "450 lines, expected 451" in capsys.readouterr().out


ATTR = dict(models=2, runs=2, train_steps=120, reference_steps=60, production_steps=200,
            drift_at=100, jobs=1)


def _replays(name, drifted, seed, lines):
    """Whether the recorded transitions are those of make_env(name, drifted) from reset(seed),
    the recorded actions sent again (bit for bit)."""
    env = make_env(name, drifted=drifted)
    obs, _ = env.reset(seed=seed)
    for rec in lines:
        if [float(v) for v in obs] != rec["obs"]:
            return False
        nxt, _, term, trunc, _ = env.step(np.array(rec["action"], dtype=np.float32))
        if [float(v) for v in nxt] != rec["next_obs"]:
            return False
        obs = env.reset()[0] if (term or trunc) else nxt
    return True


@pytest.mark.parametrize("drift,dim,base", [("joint0-gear", 0, 2000), ("joint1-gear", 1, 3000)])
def test_attribution_set_records_its_drift(tmp_path, drift, dim, base):
    record.record_env("reacher", "attribution", tmp_path, **ATTR, drift=drift)
    man = json.loads((tmp_path / "manifest.json").read_text())
    assert man["drift_name"] == drift and man["drifted_action"] == dim
    assert man["drift"].startswith(f"motor gear of joint {dim} only")
    assert man["seed_base"] == base and man["drift_at"] == 100
    assert [m["seed"] for m in man["models"]] == [base, base + 100]
    assert list(man)[-2:] == ["drift_name", "drifted_action"]
    for m, entry in enumerate(man["models"]):
        s = base + 100 * m
        for r, rel in enumerate(entry["production"]):
            lines = [json.loads(x) for x in (tmp_path / rel).read_text().splitlines()]
            assert len(lines) == 200
            # 0..99 the undrifted env, 100.. this drift's env (not the paper's), seed s + 10 + R.
            assert _replays("reacher", False, s + 10 + r, lines[:100])
            assert _replays("reacher", drift, s + 10 + r, lines[100:])
            assert not _replays("reacher", True, s + 10 + r, lines[100:])
            assert not _replays("reacher", False, s + 10 + r, lines[100:])
        lines = [json.loads(x) for x in (tmp_path / entry["train"]).read_text().splitlines()]
        assert _replays("reacher", False, s, lines)
    args = argparse.Namespace(train_steps=120, reference_steps=60, production_steps=200,
                              calibration_steps=0, undrifted_steps=0)
    assert check_recordings.check_dir(tmp_path, args)


def test_check_catches_a_bad_drift_key(tmp_path, capsys):
    record.record_env("reacher", "attribution", tmp_path, **ATTR, drift="joint0-gear")
    args = argparse.Namespace(train_steps=120, reference_steps=60, production_steps=200,
                              calibration_steps=0, undrifted_steps=0)
    path = tmp_path / "manifest.json"
    man = json.loads(path.read_text())
    for bad in ({"drifted_action": 2}, {"drift_name": None}, {"drifted_action": 1},
                {"drifted_action": False}, {"drift_name": "main-engine"}):
        path.write_text(json.dumps({**man, **bad}))
        assert not check_recordings.check_dir(tmp_path, args)
    del man["drifted_action"]
    path.write_text(json.dumps(man))
    assert not check_recordings.check_dir(tmp_path, args)
    assert "keys" in capsys.readouterr().out


def test_drifts_and_sets_pair_up(tmp_path):
    assert record.seed_base_of("reacher", "tune") == 0
    assert record.seed_base_of("reacher", "holdout") == 1000
    assert record.seed_base_of("lunar-lander", "attribution", "main-engine") == 4000
    assert record.seed_base_of("lunar-lander", "attribution", "side-engine") == 5000
    for args in [("reacher", "tune", "joint0-gear"), ("reacher", "holdout", "joint1-gear"),
                 ("reacher", "attribution"), ("pendulum", "attribution", "joint0-gear"),
                 ("reacher", "attribution", "main-engine")]:
        with pytest.raises(SystemExit):
            record.seed_base_of(*args)
    with pytest.raises(SystemExit):
        record.record_env("reacher", "attribution", tmp_path, **{**ATTR, "models": 11},
                          drift="joint0-gear")
    # No two drifts' (or sets') seeds meet: every seed a set may use lies in its own 1000.
    bases = sorted([0, 1000] + list(record.ATTRIBUTION_SEEDS.values()))
    assert all(b - a >= 100 * record.MAX_ATTRIBUTION_MODELS for a, b in zip(bases, bases[1:]))


def test_check_knows_every_single_drift():
    from envs import SINGLE_DRIFTS

    assert check_recordings.DRIFTED_ACTIONS == {
        (e, d): dim for e, ds in SINGLE_DRIFTS.items() for d, (dim, _) in ds.items()}
