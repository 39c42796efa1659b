"""The driving scene: the first episode of an evaluation, read back from the .rrd."""

import numpy as np
from rerun.chunk import RrdReader

from common.env.pomdp import in_metres
from common.run import builder
from common.run.acting import ActingPolicy, evaluate
from common.telemetry.recorder import Telemetry, eval_entities
from common.telemetry.scene import scene_logger
from tests.conftest import small_config


def rows_by_entity(path):
    """entity -> list of (scene_frame or None, {component: value}) rows."""
    out = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        table = chunk.to_record_batch().to_pydict()
        n = len(next(iter(table.values())))
        for i in range(n):
            frame = table.get("scene_frame", [None] * n)[i]
            out.setdefault(str(chunk.entity_path), []).append(
                (frame, {k: v[i] for k, v in table.items() if ":" in k}))
    return out


def test_the_first_eval_episode_is_logged_frame_by_frame(tmp_path):
    cfg = small_config("bagsac", tmp_path)
    cfg.train.eval_episodes = 2
    cfg.pomdp.occlusion_prob = 0.5
    tel = Telemetry(tmp_path / "run", "actor-eval", "scene-test")
    envs = builder.make_eval_envs(cfg)
    result = evaluate(ActingPolicy.fresh(cfg), envs, cfg, builder.eval_base_seed(cfg),
                      scene_logger(cfg, tel), label=1500)
    tel.scalars(1500, eval_entities(result))
    tel.close()
    rows = rows_by_entity(tel.path)
    vehicles = [(f, r) for f, r in rows["/scene/road/vehicles"] if f is not None]
    frames = [f for f, _ in vehicles]
    assert frames == list(range(len(frames)))  # one frame per step of one episode only
    first_length = len(frames)
    assert first_length < result.mean_length * 2 + 1
    assert any(r[0] is None for r in rows["/scene/road/lanes"])  # static lane markings
    per_frame = [r["Boxes2D:labels"] for _, r in vehicles]
    assert all(sum(lab.startswith("ego") for lab in labels) == 1 for labels in per_frame)
    assert any("n1 occluded" in labels or "n2 occluded" in labels for labels in per_frame)
    seen = [sum(lab.endswith(" seen") for lab in labels) for labels in per_frame]
    assert max(seen) <= cfg.env.observed_vehicles - 1 and any(seen)
    noise = [r.get("LineStrips2D:strips") or [] for f, r in rows["/scene/road/noise"]
             if f is not None]
    assert [len(n) for n in noise] == seen  # a line from each seen box to its true one
    text = next(r["TextDocument:text"][0] for f, r in rows["/scene/info"] if f is not None)
    assert "eval at env step 1500" in text and "action" in text and "reward" in text
    assert len([f for f, _ in rows["/scene/reward"] if f is not None]) == first_length
    eval_rows = rows["/eval/collision_rate"]
    assert eval_rows and all(f is None for f, _ in eval_rows)  # later scalars are not on the scene timeline


def test_in_metres_undoes_the_normalisation(tmp_path):
    cfg = small_config("bagsac", tmp_path)
    env = builder.make_eval_envs(cfg)[0]
    state, _ = env.reset(seed=3)
    rows = in_metres(env.env.unwrapped.observation_type,
                     state.reshape(cfg.env.observed_vehicles, -1))
    ego = env.env.unwrapped.vehicle
    assert np.allclose(rows[0, 1:3], ego.position, atol=1e-3)
    others = [v for v in env.env.unwrapped.road.vehicles if v is not ego]
    nearest = min(others, key=lambda v: abs(v.position[0] - ego.position[0]))
    assert np.allclose(rows[1, 1:3] + rows[0, 1:3], nearest.position, atol=1e-2)


def test_the_scene_marks_the_frames_of_blind_spells(tmp_path):
    cfg = small_config("bagsac", tmp_path)
    cfg.train.eval_episodes = 1
    cfg.pomdp.occlusion_mode, cfg.pomdp.mean_clear_steps, cfg.pomdp.mean_blind_steps = \
        "blackout", 3.0, 3.0
    tel = Telemetry(tmp_path / "run", "actor-eval", "scene-blind")
    evaluate(ActingPolicy.fresh(cfg), builder.make_eval_envs(cfg), cfg,
             builder.eval_base_seed(cfg), scene_logger(cfg, tel), label=300)
    tel.close()
    texts = [r["TextDocument:text"][0] for f, r in rows_by_entity(tel.path)["/scene/info"]
             if f is not None]
    marked = ["BLIND SPELL" in t for t in texts]
    assert any(marked) and not all(marked)
