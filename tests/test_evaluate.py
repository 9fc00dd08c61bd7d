"""Evaluation metrics (docs/algorithm.md, "Metrics") and the bootstrap CIs, on tiny untrained runs."""

import dataclasses
import json
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from riskmarl.experiments import eval_stats
from riskmarl.experiments import evaluate as ev
from riskmarl.algos import Config, Trainer
from riskmarl.algos.config import METHOD_FIELDS
from riskmarl.experiments.layout import read_eval, write_eval
from riskmarl.experiments.stats import bootstrap_ci, summarise

pytestmark = pytest.mark.xdist_group("evaluate")  # one worker: the module's tests share one evaluation

# max_batch=64: several chunks of start states, the last one padded
SETTINGS = dict(episodes=96, start_states=5, rollouts=16, continuing_steps=60, max_batch=64)
METRICS = ("return_mean", "return_var_total", "return_var_total_undiscounted", "vor", "vor_se", "vor_continuing",
           "cvar", "cvar_total", "cvar_total_se")


def untrained_runs(trainer, seeds):
    """Stacked RunState of untrained runs: Glorot-uniform actor and critic weights, zero
    elsewhere. ``jax.vmap(trainer.init)`` would do as well, but compiling it takes a
    quarter of this file's time budget on a 2-core CPU; the evaluation reads only the
    actors, the critics and the shape of ``episode_return``."""
    rng = np.random.default_rng(7)

    def glorot(path, x):
        name = getattr(path[-1], "key", None)
        if name == "w":
            limit = np.sqrt(6.0 / (x.shape[-2] + x.shape[-1]))
            return jnp.asarray(rng.uniform(-limit, limit, x.shape), x.dtype)
        return (jnp.ones if name == "noise" else jnp.zeros)(x.shape, x.dtype)  # the actors' noise scale is 1

    shapes = jax.eval_shape(jax.vmap(trainer.init), jnp.arange(seeds))
    runs = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)
    nets = jax.tree_util.tree_map_with_path(glorot, (shapes.actors, shapes.critics))
    return dataclasses.replace(runs, actors=nets[0], critics=nets[1])


@pytest.fixture(scope="module")
def setup():
    """An untrained rc-maddpg run of 2 seeds, 1 adversary vs 2 good agents (target mode: moment critics)."""
    trainer = Trainer(
        Config(algo="rc-maddpg", method="literal", delta=(0.3,), good=2, episodes=8, buffer_size=200, warmup=100,
               batch_size=32, seeds=2)
    )
    return trainer, untrained_runs(trainer, 2)


@pytest.fixture(scope="module")
def sampled(setup):
    trainer, runs = setup
    return ev.evaluate_runs(trainer, runs, jax.random.PRNGKey(1), **SETTINGS)


def test_shapes_finite_and_teams(setup, sampled):
    trainer, _ = setup
    summary, raw = sampled
    S, A = 2, 3
    assert summary["agents"] == ["adversary_0", "agent_0", "agent_1"]
    assert summary["teams"] == ["adversaries", "good"]
    assert summary["seeds"] == [0, 1] and raw["seeds"].tolist() == [0, 1]
    assert raw["returns_discounted"].shape == raw["returns_undiscounted"].shape == (S, 96, A)
    assert raw["vor_returns"].shape == raw["vor_continuing_returns"].shape == (S, 5, 16, A)
    assert raw["vor_critic_states"].shape == (S, 5, A)
    for name in METRICS:
        agents = np.array(summary["per_seed"][name], float)
        teams = np.array(summary["per_seed_team"][name], float)
        assert agents.shape == (S, A) and teams.shape == (S, 2)
        assert np.isfinite(agents).all() and np.isfinite(teams).all()
        ci = summary["mean_ci"][name]
        assert len(ci["agents"]) == A and len(ci["teams"]) == 2
        for entry, m in zip(ci["agents"], agents.mean(0)):
            assert entry["mean"] == pytest.approx(m) and entry["ci95"][0] <= m <= entry["ci95"][1]
    mean = np.array(summary["per_seed"]["return_mean"])
    team_mean = np.array(summary["per_seed_team"]["return_mean"])
    np.testing.assert_allclose(team_mean, np.stack([mean[:, 0], mean[:, 1:].sum(1)], axis=1), rtol=1e-9)
    # team variance is of the summed return, so it is not the sum of the agents' variances
    var = np.array(summary["per_seed"]["return_var_total"])
    assert not np.allclose(np.array(summary["per_seed_team"]["return_var_total"])[:, 1], var[:, 1:].sum(1))
    # law of total variance: E_s0 Var(R|s0) <= Var(R); for untrained policies the start
    # state explains most of the spread, so the gap dwarfs the sampling noise
    vor = np.array(summary["per_seed"]["vor"])
    assert (vor < 0.5 * var).all()
    assert not np.allclose(summary["per_seed"]["vor_continuing"], vor, rtol=0.05)
    # a continuing rollout's return adds the discounted tail after step 25 to its episode's
    assert np.abs(raw["vor_continuing_returns"] - raw["vor_returns"]).min() > 0


def test_vor_matches_brute_force(sampled):
    summary, raw = sampled
    for metric, data in (("vor", "vor_returns"), ("vor_continuing", "vor_continuing_returns")):
        r = raw[data].astype(np.float64)
        S, S0, K, A = r.shape
        brute = np.zeros((S, A))
        for s in range(S):
            for a in range(A):
                for i in range(S0):
                    x = r[s, i, :, a]
                    brute[s, a] += sum((v - sum(x) / K) ** 2 for v in x) / (K - 1) / S0
        np.testing.assert_allclose(summary["per_seed"][metric], brute, rtol=1e-10)
        team = r[..., 1:].sum(-1)
        brute_team = np.mean(np.var(team, axis=2, ddof=1), axis=1)
        np.testing.assert_allclose(np.array(summary["per_seed_team"][metric])[:, 1], brute_team, rtol=1e-10)
    ret = raw["returns_discounted"].astype(np.float64)
    np.testing.assert_allclose(summary["per_seed"]["return_var_total"], ret.var(axis=1, ddof=1), rtol=1e-10)
    undiscounted = raw["returns_undiscounted"].astype(np.float64)
    np.testing.assert_allclose(summary["per_seed"]["return_mean"], undiscounted.mean(axis=1), rtol=1e-12)


def test_returns_match_a_plain_rollout(setup, sampled):
    """Re-run single rollouts, unbatched, from their start state and key: checks the
    discounting (gamma^t on the reward after step t) and that chunking puts every
    rollout back in its place."""
    trainer, runs = setup
    _, raw = sampled
    E, S0, K = SETTINGS["episodes"], SETTINGS["start_states"], SETTINGS["rollouts"]
    seed_keys = jax.vmap(lambda s: jax.random.fold_in(jax.random.PRNGKey(1), s))(jnp.arange(2))
    states, noise, _ = ev._draws(trainer, E, S0, K, seed_keys)
    gamma, T = trainer.cfg.gamma, trainer.T

    @jax.jit
    def plain(actors, state, key):
        def body(state, noise_t):  # the rollout's noise: one draw of all its steps
            raw = trainer.actor_outputs(actors, trainer.env.observations(state))
            state = trainer.env.physics_step(state, trainer.act(raw, noise_t, "sample"))
            return state, trainer.env.rewards(state)

        _, r = jax.lax.scan(body, state, trainer.action_noise(actors, key, (SETTINGS["continuing_steps"],)))  # (steps, A)
        w = gamma ** jnp.arange(r.shape[0])[:, None]
        return (w * r)[:T].sum(0), r[:T].sum(0), (w * r).sum(0)

    pick = lambda tree, *i: jax.tree_util.tree_map(lambda x: np.asarray(x)[i], tree)  # noqa: E731
    for s, i, j in ((1, 4, 9), (0, 2, 15)):  # a vor rollout in the padded last chunk, one in another
        disc, undisc, cont = plain(pick(runs.actors, s), pick(states, s, E + i), noise[s, E + i * K + j])
        np.testing.assert_allclose(raw["vor_returns"][s, i, j], disc, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(raw["vor_continuing_returns"][s, i, j], cont, rtol=1e-5, atol=1e-5)
    for s, e in ((0, 95), (1, 40)):
        disc, undisc, _ = plain(pick(runs.actors, s), pick(states, s, e), noise[s, e])
        np.testing.assert_allclose(raw["returns_discounted"][s, e], disc, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(raw["returns_undiscounted"][s, e], undisc, rtol=1e-5, atol=1e-5)


def test_vor_critic_and_constraint(setup, sampled):
    trainer, runs = setup
    summary, raw = sampled
    assert trainer.critic_names == ("q", "moment", "penalised") and trainer.cfg.bootstrap_at_time_limit
    assert summary["vor_critic_compare_with"] == "vor_continuing"
    crit = np.array(summary["per_seed"]["vor_critic"])
    np.testing.assert_allclose(crit, raw["vor_critic_states"].mean(axis=1), rtol=1e-6)
    ref = np.array(summary["per_seed"]["vor_continuing"])
    np.testing.assert_allclose(summary["per_seed"]["vor_critic_rel_error"], (crit - ref) / ref, rtol=1e-9)
    assert "vor_critic" not in summary["per_seed_team"] and "teams" not in summary["mean_ci"]["vor_critic"]
    assert summary["delta"] == [0.3, 0.3, 0.3]
    vor = np.array(summary["per_seed"]["vor"])
    assert summary["satisfied"] == (vor <= 0.3).tolist()
    assert summary["satisfied_mean"] == (vor.mean(0) <= 0.3).tolist()


def test_vor_critic_reads_the_moment_critics(setup):
    """Constant critics Q = q, W = w (penalised Q = 99) give Lambda = w - q^2 at every state."""
    trainer, runs = setup
    assert trainer.cfg.variance_critic == "second-moment"
    q, w = 0.5, jnp.array([1.0, 2.0, 3.0])

    def constant(value, layers):  # the last layer: zero weights, the constant as its bias
        last = {"w": jnp.zeros_like(layers[-1]["w"]), "b": jnp.full_like(layers[-1]["b"], value)}
        return [*layers[:-1], last]

    c = runs.critics
    critics = {"q": tuple(constant(q, net) for net in c["q"]),
               "moment": tuple(constant(w[i], net) for i, net in enumerate(c["moment"])),
               "penalised": tuple(constant(99.0, net) for net in c["penalised"])}
    runs = dataclasses.replace(runs, critics=critics)
    summary, _ = ev.evaluate_runs(trainer, runs, jax.random.PRNGKey(1), **SETTINGS)  # compiled already
    np.testing.assert_allclose(summary["per_seed"]["vor_critic"], np.broadcast_to(w - q**2, (2, 3)), rtol=1e-6)


def test_summary_without_moment_critics_or_constraint(sampled):
    _, raw = sampled
    trainer = Trainer(Config(good=2, episodes=8, buffer_size=200, warmup=100, batch_size=32, seeds=2))
    raw = {k: v for k, v in raw.items() if k != "vor_critic_states"}
    summary = eval_stats.summarise_returns(trainer, raw, ev.EvalSettings(**SETTINGS))
    for key in ("vor_critic_compare_with", "delta", "satisfied", "satisfied_95", "satisfied_mean"):
        assert key not in summary
    assert set(summary["per_seed"]) == set(METRICS)


def test_start_states_and_noise_are_paired_across_algorithms(setup, sampled):
    """The evaluation key depends on the seed, not the algorithm: MADDPG given the RC-MADDPG
    run's actors simulates exactly the same returns; only the first ``continuing_start_states``
    start states run on past the episode, and their episodes are unchanged by it."""
    trainer, runs = setup
    _, raw = sampled
    risk_free = {f.name: None for f in METHOD_FIELDS} | {"method": None, "delta": ()}
    maddpg = Trainer(dataclasses.replace(trainer.cfg, algo="maddpg", **risk_free))
    few = {**SETTINGS, "continuing_start_states": 2}
    summary, other = ev.evaluate_runs(maddpg, runs, jax.random.PRNGKey(1), **few)
    for k in ("returns_discounted", "returns_undiscounted", "vor_returns"):
        np.testing.assert_array_equal(other[k], raw[k], err_msg=k)
    np.testing.assert_array_equal(other["vor_continuing_returns"], raw["vor_continuing_returns"][:, :2])
    assert "vor_critic_states" not in other and "satisfied" not in summary


def test_vor_standard_error_and_confident_satisfaction(setup, sampled):
    """vor_se is the bootstrap standard error over start states; satisfied_95 asks vor's upper
    95% limit, not vor itself, to be under delta."""
    trainer, runs = setup
    summary, raw = sampled
    per_state = raw["vor_returns"].astype(np.float64).var(axis=2, ddof=1)  # (S, S0, A)
    rng = np.random.default_rng(0)
    idx = rng.integers(0, per_state.shape[1], (20000, per_state.shape[1]))
    boot = per_state[:, idx].mean(axis=2).std(axis=1)
    S0 = per_state.shape[1]
    np.testing.assert_allclose(summary["per_seed"]["vor_se"], boot * np.sqrt(S0 / (S0 - 1)), rtol=0.03)
    vor, se = np.array(summary["per_seed"]["vor"]), np.array(summary["per_seed"]["vor_se"])
    assert np.all(se > 0)
    between = vor + 0.5 * se  # over the point value, under its upper limit
    assert np.all(eval_stats.satisfied(vor, between)) and not np.any(eval_stats.satisfied_95(vor, se, between))
    assert np.all(eval_stats.satisfied_95(vor, se, vor + 1.7 * se))
    np.testing.assert_array_equal(summary["satisfied_95"], eval_stats.satisfied_95(vor, se, summary["delta"]))


def test_argmax_is_deterministic_given_start_state(setup):
    trainer, runs = setup
    summary, raw = ev.evaluate_runs(trainer, runs, jax.random.PRNGKey(2), **{**SETTINGS, "actions": "argmax"})
    r = raw["vor_continuing_returns"]
    assert np.abs(r - r[:, :, :1]).max() <= 1e-6 * (1 + np.abs(r).max())
    assert np.max(summary["per_seed"]["vor"]) <= 1e-10
    assert np.min(summary["per_seed"]["return_var_total"]) > 1e-3
    assert summary["settings"]["actions"] == "argmax"


def test_write_read_round_trip(tmp_path, sampled):
    summary, raw = sampled
    json_path, npz_path = write_eval(tmp_path / "out", summary, raw)
    json.loads(json_path.read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    with zipfile.ZipFile(npz_path) as z:
        assert sorted(z.namelist()) == sorted(f"{k}.npy" for k in raw)
    back_summary, back_raw = read_eval(tmp_path / "out")  # allow_pickle=False inside
    assert back_summary == json.loads(json.dumps(summary))
    assert back_raw.keys() == raw.keys()
    for k in raw:
        np.testing.assert_array_equal(back_raw[k], raw[k])
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["eval.json", "eval_returns.npz"]


def test_settings_are_checked(setup):
    trainer, runs = setup
    for bad in ({"rollouts": 1}, {"continuing_steps": 10}, {"actions": "mode"}, {"episodes": 0}):
        with pytest.raises(ValueError):
            ev.evaluate_runs(trainer, runs, jax.random.PRNGKey(0), **{**SETTINGS, **bad})
    single = dataclasses.replace(runs, episode_return=runs.episode_return[0])  # one seed's shapes, no seed axis
    with pytest.raises(ValueError, match="stacked over seeds"):
        ev.evaluate_runs(trainer, single, jax.random.PRNGKey(0), **SETTINGS)


def test_bootstrap_ci():
    rng = np.random.default_rng(0)
    few, many = rng.normal(1.0, 2.0, 5), rng.normal(1.0, 2.0, 200)
    for x in (few, many):
        mean, lo, hi = bootstrap_ci(x)
        assert mean == pytest.approx(x.mean()) and lo < mean < hi
    assert np.ptp(bootstrap_ci(many)[1:]) < np.ptp(bootstrap_ci(few)[1:])
    assert bootstrap_ci(few, seed=3) == bootstrap_ci(few, seed=3)
    assert bootstrap_ci(few, seed=3) != bootstrap_ci(few, seed=4)
    # trailing axes: each column as if alone, from the same resamples
    cols = np.stack([few, 10 * few], axis=1)
    m, lo, hi = bootstrap_ci(cols)
    np.testing.assert_allclose([m[0], lo[0], hi[0]], bootstrap_ci(few))
    np.testing.assert_allclose([m[1], lo[1], hi[1]], 10 * np.array(bootstrap_ci(few)))
    assert bootstrap_ci([2.5]) == (2.5, 2.5, 2.5)
    wide = bootstrap_ci(few, confidence=0.99)
    assert wide[1] <= bootstrap_ci(few)[1] and wide[2] >= bootstrap_ci(few)[2]
    s = summarise([1.0, float("nan")])
    assert s["mean"] is None and s["ci95"] == [None, None] and s["per_seed"] == [1.0, None]
    json.dumps(summarise(few), allow_nan=False)


def test_printed_table_names_the_bounds_the_seeds_within_them_and_few_seeds(capsys):
    """riskmarl evaluate of an rc-maddpg run: each agent's delta and the seeds whose vor is within
    it; with fewer than 5 seeds a note that the bracket is about their range."""
    import re

    from riskmarl.cli import _print_eval

    e = {"mean": 0.5, "ci95": [0.4, 0.6]}
    summary = {"seeds": [3, 4, 5], "agents": ["adversary_0", "agent_0"], "teams": ["adversaries", "good"],
               "mean_ci": {"vor": {"agents": [e, e], "teams": [e, e]}},
               "delta": [0.03, 0.005], "satisfied": [[True, False], [False, False], [True, False]]}
    _print_eval(summary)
    out = capsys.readouterr().out
    assert "evaluation: mean over 3 seeds" in out
    assert "3 seed(s): with fewer than 5 a bracket is about the range of the seeds' values, not a 95% CI" in out
    assert re.search(r"adversary_0\s*│\s*0\.03\s*│\s*2/3: 3, 5", out)
    assert re.search(r"agent_0\s*│\s*0\.005\s*│\s*0/3", out)
    _print_eval({**summary, "seeds": list(range(5)), "satisfied": [[True, True]] * 5})
    out = capsys.readouterr().out
    assert "fewer than 5" not in out and "5/5: 0, 1, 2, 3, 4" in out


def test_a_fresh_eval_json_follows_its_schema(tmp_path, sampled):
    """eval.json as written, parsed back, against eval.schema.json; and what the validator refuses."""
    from riskmarl.experiments.schema import check_eval, errors, eval_schema

    summary, raw = sampled
    path, _ = write_eval(tmp_path, {**summary, "trained_frames": 200}, raw)
    written = json.loads(path.read_text())
    assert errors(written, eval_schema()) == []
    assert "vor_critic" in written["per_seed"] and "delta" in written  # rc-maddpg: its optional fields too
    maddpg = {**written, "settings": {**written["settings"], "algo": "maddpg", "variance_critic": None, "key": None}}
    assert errors(maddpg, eval_schema()) == []  # what a MADDPG stage writes
    bad = {**written, "per_seed": {**written["per_seed"], "vor": [["x"] * 3] * 2}}
    assert errors(bad, eval_schema())[0].startswith("$.per_seed.vor[0][0]: str")
    no_agents = {k: v for k, v in written.items() if k != "agents"}
    with pytest.raises(ValueError, match=r"\$: no 'agents'"):
        check_eval(no_agents)
    with pytest.raises(ValueError, match="does not follow"):  # write_eval refuses to write it
        write_eval(tmp_path / "bad", bad, raw)
    assert not (tmp_path / "bad" / "eval.json").exists()
    from riskmarl.errors import UsageError
    from riskmarl.experiments.layout import read_summary

    (tmp_path / "hand").mkdir()
    (tmp_path / "hand" / "eval.json").write_text(json.dumps(bad))
    with pytest.raises(UsageError, match="per_seed.vor"):  # report, compare and the plots read it so
        read_summary(tmp_path / "hand")


def test_every_kept_eval_json_follows_the_schema_that_the_docs_and_the_package_name():
    from pathlib import Path

    from riskmarl.experiments.schema import errors, eval_schema

    root = Path(__file__).parent.parent
    kept = sorted((root / "results").glob("**/eval.json"))
    assert kept and all(errors(json.loads(p.read_text()), eval_schema()) == [] for p in kept)
    assert eval_schema()["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert "src/riskmarl/experiments/eval.schema.json" in (root / "docs" / "eval-schema.md").read_text()
    assert '"eval.schema.json"' in (root / "pyproject.toml").read_text()  # shipped as package data
