"""Evaluation protocols: bookkeeping on scripted policies with known outcomes, and the DMPC baseline."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxform import env, episodes, evaluate, protocols
from jaxform.agents.dmpc import controller
from jaxform.env.observation import column, observe, scan
from jaxform.safety.params import FilterParams

CONFIGS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "configs")
P = env.EnvParams()
OFF = FilterParams(mode="off", iterations=2)


def straight(p):
    """Full speed, no turning: hits a wall within 10 m / 0.075 m per step."""
    return lambda obs: jnp.broadcast_to(jnp.array([p.v_max, 0.0]), (obs.shape[0], 2))


def stop(p):
    """Never moves: every robot is stuck after stuck_steps."""
    return lambda obs: jnp.zeros((obs.shape[0], 2))


def circle(p):
    """Drives small circles (0.2 m radius): never stuck, never near a target."""
    return lambda obs: jnp.broadcast_to(jnp.array([0.15, p.w_max]), (obs.shape[0], 2))


def translate(p):
    """For N = 3: each robot drives to its slot p_i + (target - centroid); the centroid is the mean of
    itself and its two neighbours, all in its observation, so the formation translates to the target."""
    def vec(obs, d, a):
        return obs[:, column(p, d), None] * jnp.stack([jnp.cos(obs[:, column(p, a)]), jnp.sin(obs[:, column(p, a)])], -1)

    def act(obs):
        nbrs = vec(obs, "d_nbr_prev", "a_nbr_prev") + vec(obs, "d_nbr_next", "a_nbr_next")
        slot = vec(obs, "d_target", "a_target") - nbrs / 3.0
        bearing = jnp.arctan2(slot[:, 1], slot[:, 0])
        v = jnp.clip(jnp.linalg.norm(slot, axis=-1), 0.0, p.v_max) * jnp.clip(jnp.cos(bearing), 0.2, 1.0)
        return jnp.stack([v, jnp.clip(2.0 * bearing, -p.w_max, p.w_max)], -1)

    return act


def run(case, act, fp=OFF, key=0):
    fn = jax.jit(lambda keys: episodes.run_episodes(keys, act, case.params, fp, case.steps, case.path_tests))
    rec = fn(jax.random.split(jax.random.PRNGKey(key), case.episodes))
    return rec, episodes.summarise(case, rec)


def single(episodes=8, steps=300, stuck_ends=True, **kw):
    c = protocols.cases("goal", P, episodes, steps, stuck_ends)[0]
    return protocols.Case(c.label, c.params.replace(**kw), episodes, steps)


def test_a_policy_that_drives_into_the_wall_collides_every_time():
    rec, row = run(single(), straight(P))
    assert row["collision"] == 1.0 and row["success"] == 0.0 and row["timeout"] == 0.0
    assert row["collision_obstacle"] == 0.0  # an empty arena
    assert row["collision_wall"] + row["collision_robot"] >= 1.0
    assert np.all(np.asarray(rec["length"]) < 5.0 / (P.v_max * P.dt) * 1.5)
    assert row["min_clearance_m"] < P.collision_dist


def test_a_policy_that_stalls_times_out_stuck_after_stuck_steps():
    """With the training's stuck rule (train.eval_stuck_ends) the test ends after stuck_steps; by default,
    as the paper's tests, only at the step limit, still reported stuck."""
    rec, row = run(single(), stop(P))
    assert row["timeout"] == 1.0 and row["stuck"] == 1.0 and row["collision"] == 0.0
    np.testing.assert_array_equal(np.asarray(rec["length"]), P.stuck_steps)
    assert np.isnan(row["time_s"])
    rec, row = run(single(stuck_ends=False, steps=120), stop(P))
    assert row["timeout"] == 1.0 and row["stuck"] == 1.0 and row["collision"] == 0.0
    np.testing.assert_array_equal(np.asarray(rec["length"]), 120)
    assert not protocols.cases("configs", P)[0].params.stuck_ends and not protocols.cases("spath", P)[0].params.stuck_ends


def test_a_policy_that_reaches_the_target_succeeds_and_its_times_are_episode_lengths():
    case = single(episodes=32, steps=400, start="in_formation")
    rec, row = run(case, translate(case.params), FilterParams(mode="certified", iterations=5))
    out = np.asarray(rec["outcome"])
    assert row["collision"] == 0.0  # the certified filter
    assert row["success"] >= 0.8
    ok = out == episodes.SUCCESS
    assert row["time_s"] == pytest.approx(np.mean(np.asarray(rec["length"])[ok]) * P.dt, rel=1e-6)
    assert row["success"] + row["collision"] + row["timeout"] == pytest.approx(1.0)


def test_records_match_an_unbatched_replay_step_by_step():
    # An independent count: step one episode in Python and find its first end by hand. With key 3, two
    # of the four episodes end at a wall and two at the target.
    case = single(episodes=4, steps=250, start="random")
    act = translate(case.params)
    rec, _ = run(case, act, key=3)
    keys = jax.random.split(jax.random.PRNGKey(3), case.episodes)
    step = jax.jit(lambda k, s, a: env.step(k, s, a, case.params))
    reset, act = jax.jit(lambda k: env.reset(k, case.params)), jax.jit(act)
    for e in range(case.episodes):
        k0, k1 = jax.random.split(keys[e])
        obs, s = reset(k0)
        form = []
        for t, kk in enumerate(jax.random.split(k1, case.steps)):
            obs, s, _, term, trunc, info = step(kk, s, act(obs))
            form.append(float(info["formation_error"]))
            if bool(term | trunc):
                want = (episodes.COLLISION if bool(info["collision"]) else
                        episodes.SUCCESS if bool(info["goal_reached"]) else episodes.TIMEOUT)
                hit = [bool(np.any(info[f"collision_{k}"])) for k in episodes.HIT_KINDS]
                break
        assert int(rec["outcome"][e]) == want
        assert [bool(int(rec["hit"][e]) >> i & 1) for i in range(3)] == hit
        assert int(rec["length"][e]) == t + 1
        assert float(rec["formation_error"][e]) == pytest.approx(np.mean(form), rel=1e-4)


def test_spath_counts_target_timeouts_and_goals():
    case = protocols.cases("spath", P, 4)[0]
    rec, row = run(case, circle(P))
    goals, timeouts = np.asarray(rec["goals"]), np.asarray(rec["target_timeouts"])
    # Circling never gets stuck: every target is either reached (by chance) or times out.
    np.testing.assert_array_equal(goals + timeouts, case.params.path_len)
    assert timeouts.sum() >= 3 * case.params.path_len
    np.testing.assert_array_equal(np.asarray(rec["outcome"]), episodes.SUCCESS)  # the path was completed
    never = timeouts == case.params.path_len
    np.testing.assert_array_equal(np.asarray(rec["length"])[never], case.params.path_len * case.params.target_steps)
    assert row["goals_reached"] == pytest.approx(goals.sum() / (4 * case.params.path_len))
    assert row["target_timeouts"] == timeouts.sum()
    # Standing still is stuck after 30 steps, but an S-path goes on (the paper's test): every target
    # times out after its 200 steps and the path ends complete, with no goals.
    rec, row = run(case, stop(P))
    np.testing.assert_array_equal(np.asarray(rec["target_timeouts"]), case.params.path_len)
    np.testing.assert_array_equal(np.asarray(rec["goals"]), 0)
    np.testing.assert_array_equal(np.asarray(rec["length"]), case.params.path_len * case.params.target_steps)
    np.testing.assert_array_equal(np.asarray(rec["outcome"]), episodes.SUCCESS)
    assert row["stuck"] == 1.0 and row["goals_reached"] == 0.0
    # The formation translating along the path reaches targets; every test is a different path/start.
    case = protocols.Case(case.label, case.params, 8, case.steps, True)
    rec, row = run(case, translate(P), FilterParams(mode="certified", iterations=5))
    assert row["goals_reached"] > 0.25 and row["collisions_per_test"] == 0.0
    assert np.all(np.asarray(rec["goals"]) + np.asarray(rec["target_timeouts"]) <= case.params.path_len)


def test_protocols_cover_the_papers_tables():
    labels = {p: [c.label for c in protocols.cases(p, P)] for p in protocols.PROTOCOLS}
    assert [c.episodes for c in protocols.cases("goal", P)] == [1000]
    assert protocols.cases("spath", P)[0].episodes == 120
    assert labels["configs"] == ["in_formation", "three_corners", "centerline", "collinear", "face_to_face"]
    assert labels["more_obstacles"] == ["4 static", "5 static", "6 static", "7 static", "8 static", "3 dynamic",
                                        "4 dynamic"]
    assert [c.params.n_robots for c in protocols.cases("generalisation", P)] == [3, 4, 5, 6, 7, 8]
    for p in protocols.PROTOCOLS:
        for c in protocols.cases(p, P):
            env.check_env_params(c.params)
    with pytest.raises(ValueError, match="protocol"):
        protocols.cases("nope", P)
    # the tests' goal is the paper's 0.2 m whatever radius the run trained with
    for p in protocols.PROTOCOLS:
        assert {c.params.goal_radius for c in protocols.cases(p, P.replace(goal_radius=0.1))} == {0.2}


@pytest.mark.parametrize("radius, turn", [(2.0, 0.0), (3.0, 0.8)])
def test_dmpc_reaches_a_target_in_an_empty_arena(radius, turn):
    # Each DMPC tracks the centroid's target itself (paper V-B), so it succeeds when the robots close in
    # on the target from around it: here from a triangle of the given radius, headings off by `turn`.
    # (From a formation beside the target the lead robot takes the target's place and the centroid
    # stays behind it: the positioning problem the paper reports for DMPC.)
    from conftest import make_state
    p1 = P.replace(mode="single")
    act = controller(p1)
    target = np.array([1.0, -0.5])
    ang = np.array([0.3, 0.3 + 2 * np.pi / 3, 0.3 + 4 * np.pi / 3])
    pose = np.stack([target[0] + radius * np.cos(ang), target[1] + radius * np.sin(ang), ang + np.pi + turn], -1)
    s = make_state(p1, pose, target=tuple(target), d_ref=1.0)
    obs, _ = jax.jit(lambda s: observe(s, p1, scan(s, p1)))(s)

    @jax.jit
    def go(obs, s):
        def body(c, k):
            obs, s, done, hit = c
            obs2, s2, _, term, trunc, info = env.step(k, s, act(obs), p1)
            return (obs2, s2, done | info["goal_reached"], hit | (info["collision"] & ~done)), info["d_centroid_target"]
        return jax.lax.scan(body, (obs, s, jnp.bool_(False), jnp.bool_(False)),
                            jax.random.split(jax.random.PRNGKey(0), 300))

    (_, _, reached, hit), d = go(obs, s)
    assert bool(reached) and not bool(hit), f"closest approach {float(jnp.min(d)):.2f} m"


def test_cli_writes_json_and_markdown(tmp_path, capsys):
    code = evaluate.main(["heuristic", "--protocol", "goal_obstacles", "--episodes", "3", "--steps", "10",
                          "--filter", "off", "--set", f"train.out={tmp_path}", "--set", "env.n_robots=4"])
    assert code == 0
    # 3 episodes and 10 steps are not the protocol's defaults: the files say so (a short check never
    # replaces a full result)
    stem = tmp_path / "heuristic" / "eval" / "goal_obstacles_off_episodes3_steps10"
    res = json.loads(stem.with_suffix(".json").read_text())
    assert [(r["n_robots"], r["episodes"]) for r in res["rows"]] == [(4, 3)]
    assert res["filter_settings"]["mode"] == "off" and res["filter_settings"]["solver"] == "fast"  # what ran, recorded
    assert res["rows"][0]["timeout"] == 1.0  # 10 steps are too few to reach anything
    md = stem.with_suffix(".md").read_text()
    assert md.count("\n") == 3 and "with obstacles" in md
    assert "nan" not in md and md.splitlines()[2].split(" | ")[4] == "-"  # no goal reached: no time
    # --skip-existing: a finished evaluation (its JSON) with the same seed and steps is read back, not rerun
    path = stem.with_suffix(".json")
    path.write_text(json.dumps({**res, "wall_s": 123.0}))
    args = ["heuristic", "--protocol", "goal_obstacles", "--episodes", "3", "--filter", "off", "--set", f"train.out={tmp_path}",
            "--set", "env.n_robots=4", "--skip-existing"]
    capsys.readouterr()
    assert evaluate.main(args + ["--steps", "10"]) == 0
    assert "skipped" in capsys.readouterr().out and json.loads(path.read_text())["wall_s"] == 123.0
    assert evaluate.main(args + ["--steps", "11"]) == 0  # other steps: evaluated again, into their own file
    other = json.loads(path.with_name("goal_obstacles_off_episodes3_steps11.json").read_text())
    assert other["steps"] == 11 and json.loads(path.read_text())["wall_s"] == 123.0
    assert evaluate.main(args + ["--steps", "10", "--seed", "1"]) == 0  # other trials: their own file too
    drawn = json.loads(path.with_name("goal_obstacles_off_episodes3_steps10_evalseed1.json").read_text())
    assert drawn["seed"] == 1 and json.loads(path.read_text())["wall_s"] == 123.0
    capsys.readouterr()
    for bad, msg in [(["--episodes", "0"], "--episodes: must be at least 1, got 0"),
                     (["--steps", "0"], "--steps: must be at least 1, got 0"),
                     (["--render", "-1"], "--render: must be at least 0, got -1"),
                     (["--agent-seed", "-1"], "--agent-seed: must be at least 0, got -1")]:
        assert evaluate.main(["heuristic", *bad, "--set", f"train.out={tmp_path}"]) == 2
        assert capsys.readouterr().err.strip() == f"error: {msg}"
    assert evaluate.main(["heuristic", "--set", "env.n_robots=2"]) == 2
    assert "n_robots" in capsys.readouterr().err


def test_render_names_its_gifs_after_the_evaluation_and_replays_whole_episodes(tmp_path):
    """--render: one GIF per rendered episode, named after the evaluation's file (so with the filter, and a
    render under another filter does not replace it), with a frame every second step of the replayed episode."""
    from PIL import Image

    assert evaluate.main(["heuristic", "--episodes", "2", "--steps", "10", "--render", "1", "--filter", "off",
                          "--set", f"train.out={tmp_path}"]) == 0
    d = tmp_path / "heuristic" / "eval"
    gifs = sorted(p.name for p in d.glob("*.gif"))
    label = protocols.cases("goal", P, 2)[0].label.replace(" ", "_")
    assert gifs == [f"goal_off_episodes2_steps10_{label}_0.gif"]
    # The heuristic needs more than 10 steps, so the episode times out at step 10. The state after it is the
    # auto-reset one, so states 0..9 are shown: every second one, 0, 2, 4, 6, 8, and the last, 9.
    assert json.loads((d / "goal_off_episodes2_steps10.json").read_text())["rows"][0]["timeout"] == 1.0
    with Image.open(d / gifs[0]) as im:
        assert im.n_frames == 6


@pytest.mark.parametrize("policy, start, expected", [(straight, "random", episodes.COLLISION),
                                                      (stop, "random", episodes.TIMEOUT),
                                                      (translate, "in_formation", episodes.SUCCESS)])
def test_a_replayed_episode_ends_as_the_evaluation_records_it(policy, start, expected):
    """The GIFs' replay (its last state and the outcome on its last frame) against run_episodes' records
    of the same trials."""
    case = single(episodes=3, steps=300, start=start)
    act, fp = policy(case.params), FilterParams(mode="off", iterations=2)
    rec, _ = run(case, act, fp)
    keys = jax.random.split(jax.random.PRNGKey(0), case.episodes)  # run()'s trials
    for e in range(case.episodes):
        states, _, n, outcome = episodes.replay(keys[e], act, case, fp, e)
        assert outcome == int(rec["outcome"][e]) and n == int(rec["length"][e]) - 1
    assert expected in np.asarray(rec["outcome"])


def test_final_formation_error_by_hand():
    """final_quarter_mean by hand: steps floor(3L/4) .. L-1 of an episode of L steps."""
    x = jnp.arange(10.0)
    assert float(episodes.final_quarter_mean(x, jnp.int32(8))) == pytest.approx(6.5)  # steps 6, 7
    assert float(episodes.final_quarter_mean(x, jnp.int32(10))) == pytest.approx(8.0)  # steps 7, 8, 9
    assert float(episodes.final_quarter_mean(x, jnp.int32(1))) == pytest.approx(0.0)  # the one step


def test_final_formation_error_of_a_scripted_episode():
    """The recorded formation errors (whole episode, last quarter) against the replayed poses, measured with
    numpy: mean over robots and their two ring neighbours of | |p_i - p_j| - d_ref |. The robots circle at
    different phases, so the error changes along the episode and the two means differ."""
    case = single(episodes=2, steps=80, start="random", max_steps=1000)  # 80 steps, none of them an end

    def act(obs):  # each robot its own turn rate: the triangle deforms as they drive
        w = jnp.linspace(-0.6, 0.6, obs.shape[0])
        return jnp.stack([jnp.full(obs.shape[:1], 0.15), w], -1)

    fp = FilterParams(mode="off", iterations=2)
    rec, row = run(case, act, fp)
    assert np.all(np.asarray(rec["outcome"]) == 0)  # no episode ended: the replay's poses are all the episode's
    keys = jax.random.split(jax.random.PRNGKey(0), case.episodes)
    for e in range(case.episodes):
        states, _, n, _ = episodes.replay(keys[e], act, case, fp, e)
        length = int(rec["length"][e])
        pos = np.asarray(states.pose)[1:length + 1, :, :2]  # (L, N, 2) after each step
        d_ref = float(np.asarray(states.d_ref)[0])
        err = np.mean([np.abs(np.linalg.norm(pos - np.roll(pos, k, 1), axis=-1) - d_ref) for k in (1, -1)], 0).mean(-1)
        assert float(rec["formation_error"][e]) == pytest.approx(err.mean(), abs=1e-4)
        assert float(rec["final_formation_error"][e]) == pytest.approx(err[(3 * length) // 4:].mean(), abs=1e-4)
        assert abs(err.mean() - err[(3 * length) // 4:].mean()) > 1e-3  # the test can tell them apart
    assert row["final_formation_error_m"] == pytest.approx(float(np.mean(rec["final_formation_error"])))


def test_dmpc_first_step_limit_by_hand():
    # One return dead ahead at 0.30 m: half the gap to 0.15 + 0.01 m is 0.07 m, i.e. v = 0.7 m/s; the same
    # return at bearing 60 deg (cos 1/2) allows twice that, capped at v_max; a return behind limits nothing.
    from jaxform.agents.dmpc import DMPCConfig, first_step_speed_limit
    c = DMPCConfig()
    base = np.zeros(protocols.env.observation.obs_dim(P), np.float32)
    base[: P.n_rays] = P.lidar_max

    def limit(ray, r):
        o = base.copy()
        o[ray] = r
        return float(first_step_speed_limit(jnp.asarray(o), P, c))

    assert limit(0, 0.30) == pytest.approx(0.7, abs=1e-5)
    assert limit(0, 0.16) == 0.0  # at the margin: stand still
    sixty = P.n_rays // 6  # 40 rays: ray 6 is at 54 deg; use its cosine
    cos = np.cos(2 * np.pi * sixty / P.n_rays)
    assert limit(sixty, 0.20) == pytest.approx(min(0.5 * 0.04 / (P.dt * cos), P.v_max), abs=1e-5)
    assert limit(P.n_rays // 2, 0.16) == P.v_max


def test_dmpc_first_step_limit_keeps_every_return_half_its_gap():
    # Exact geometry: after the capped step v dt along the heading, every return is still at least
    # r - gap / 2 away, and the cap is tight (some return at equality) unless it is v_max.
    from jaxform.agents.dmpc import DMPCConfig, first_step_speed_limit
    c = DMPCConfig()
    rng = np.random.default_rng(0)
    phi = np.arange(P.n_rays) * 2 * np.pi / P.n_rays
    for _ in range(50):
        o = np.zeros(protocols.env.observation.obs_dim(P), np.float32)
        o[: P.n_rays] = rng.uniform(P.lidar_min, 1.0, P.n_rays)
        v = float(first_step_speed_limit(jnp.asarray(o), P, c))
        r = o[: P.n_rays].astype(np.float64)
        pts = r[:, None] * np.stack([np.cos(phi), np.sin(phi)], -1)
        after = np.linalg.norm(pts - [v * P.dt, 0.0], axis=-1)
        need = r - 0.5 * np.maximum(r - (P.collision_dist + c.hard_margin), 0.0)
        assert np.all(after >= need - 1e-5)
        slack = (r - v * P.dt * np.cos(phi)) - need
        assert v == pytest.approx(P.v_max) or np.min(slack[np.cos(phi) > 0]) == pytest.approx(0.0, abs=1e-4)


def test_dmpc_does_not_collide_where_its_penalty_alone_did(monkeypatch):
    # The first 16 single-goal trials of seed 0: with the horizon's penalty alone, robots drive through
    # each other's zone at full speed (3 of them collided when this was written); the first-step
    # constraint turns those into stops.
    from jaxform.agents import dmpc
    case = protocols.cases("goal", P, 16, 200)[0]

    def outcomes():
        return np.asarray(episodes.case_records(dmpc.controller(P), case, OFF, 0, 0)["outcome"])

    assert not np.any(outcomes() == episodes.COLLISION)
    monkeypatch.setattr(dmpc, "first_step_speed_limit", lambda obs, p, c: jnp.float32(p.v_max))
    assert np.any(outcomes() == episodes.COLLISION)  # the scenario does test the constraint


def test_collisions_at_rest_are_told_from_the_others():
    # By hand: a collision is passive when every robot that collided had v = 0 (turning in place or not).
    f = np.array([False, False, False])
    def info(wall=f, obstacle=f, robot=f):
        return {"collision_wall": jnp.asarray(wall), "collision_obstacle": jnp.asarray(obstacle),
                "collision_robot": jnp.asarray(robot)}
    v = lambda *vs: jnp.array([[x, 0.5] for x in vs])  # noqa: E731
    assert bool(episodes.passive_collision(info(obstacle=[True, False, False]), v(0.0, 0.5, 0.5), P))
    assert not bool(episodes.passive_collision(info(obstacle=[True, False, False]), v(0.2, 0.0, 0.0), P))
    assert not bool(episodes.passive_collision(info(robot=[True, True, False]), v(0.0, 0.3, 0.0), P))
    assert not bool(episodes.passive_collision(info(), v(0.0, 0.0, 0.0), P))
    assert bool(episodes.passive_collision(info(wall=[False, True, False]), v(0.5, -0.1, 0.5), P))  # clipped to 0

    # In the env: a dynamic cylinder rolls into robots that stand still, then robots drive into a wall.
    from conftest import make_state
    p = P.replace(mode="single", n_dynamic_min=1, n_dynamic_max=1)
    pose = np.array([[0.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, -2.0, 0.0]])
    s = make_state(p, pose, target=(3.0, 3.0), dynamic=[(0.8, 0.0, 0.2, -0.3, 0.0)])
    step = jax.jit(lambda k, s, a: env.step(k, s, a, p))
    for policy, passive in ((stop(p), True), (straight(p), False)):
        st, hit = s if passive else make_state(p, pose + [[4.6, 0, 0], [0, 0, 0], [0, 0, 0]], target=(3.0, 3.0)), None
        for t in range(40):
            a = policy(jnp.zeros((3, 1)))
            _, st, _, term, _, inf = step(jax.random.PRNGKey(t), st, a)
            if bool(inf["collision"]):
                hit = bool(episodes.passive_collision(inf, a, p))
                break
        assert hit is passive, f"{'stop' if passive else 'straight'}: {hit}"
