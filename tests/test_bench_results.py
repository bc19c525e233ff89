"""`planner.bench.results` and `planner.bench.instrument` on random outcome tables (every registry
policy, a pair with one episode and one without any, ties and NaN), each statistic against a
brute-force loop over the episodes."""

import json

import numpy as np
import pytest
from outcome_tables import random_tables

from planner.bench import instrument, outcomes, policies, results

EXCLUDED = [{"pair": "class1:task1", "episode": 1, "seed": 11, "reason": "no view under 30 %"},
            {"pair": 3, "episode": 0, "seed": 3, "reason": "no view under 30 %"},
            {"pair": "class3:task3", "episode": 2, "seed": 4, "reason": "render failed"}]


def _brute_values(t, meta, table, n):
    """[P][E] a policy's value of AP table `table` after n views, one episode at a time."""
    out = {}
    for p, name in enumerate(meta["policies"]):
        policy = policies.entry(name)
        row = []
        for e in range(len(t["pair"])):
            if n == 1 or not policy.takes_a_view:
                row.append(float(t[f"{table}_initial"][e]))
            elif policy.needs_view_outcomes:
                row.append(float(t[f"{table}_redraw"][e]) if n == 2 else np.nan)
            elif n == 2:
                row.append(float(t[table][e, t["policy_choice"][e, p, 0]]))
            else:
                row.append(float(t[f"{table}_step3"][e, p]))
        out[name] = np.array(row)
    return out


def _brute_pair_means(values, pair, num_pairs):
    means = []
    for i in range(num_pairs):
        v = [x for x, q in zip(values, pair) if q == i and not np.isnan(x)]
        means.append(sum(v) / len(v) if v else np.nan)
    return means


def _brute_mean_of_pairs(values, pair, num_pairs):
    means = [m for m in _brute_pair_means(values, pair, num_pairs) if not np.isnan(m)]
    return sum(means) / len(means) if means else np.nan


@pytest.fixture(scope="module")
def tables():
    t, meta = random_tables(counts=(3, 1, 4, 0), views=6, seed=1, excluded=EXCLUDED)
    names = meta["policies"]
    # Ties: 'top' picks random's views, and those views hold the best AP of the network.
    e = np.arange(len(t["pair"]))
    t["policy_choice"][:, names.index("top"), 0] = t["policy_choice"][:, names.index("random"), 0]
    t["ap_net"][e, t["policy_choice"][:, names.index("random"), 0]] = 1.0
    # A policy without values on pair 0 after one view, and one that never took a second view.
    zero = np.flatnonzero(t["pair"] == 0)
    for i in zero:
        taken = {t["initial_index"][i], t["policy_choice"][i, names.index("random"), 0]}
        view = min(set(range(t["ap_net"].shape[1])) - taken)
        t["policy_choice"][i, names.index("entropy_ig"), 0] = view
        t["ap_net"][i, view] = np.nan
    t["ap_net_step3"][:, names.index("task_nbv")] = np.nan
    outcomes.check_tables(t, meta)
    return t, meta


@pytest.mark.parametrize("proposals, headline", [("network", "ap_net"), ("mesh", "ap_gt"),
                                                 ("mesh-both", "ap_gt_both")])
def test_every_ap_statistic_is_the_brute_force_mean_and_the_headline_the_frontends(
        tables, proposals, headline):
    t, meta = tables
    meta = {**meta, "settings": {**meta["settings"], "proposals": proposals}}
    r = results.summarize(t, meta)
    assert r.headline == headline and set(r.paired) == {f"{headline}_n2", f"{headline}_n3"}
    for table in results.AP_TABLES:
        for n in (1, 2, 3):
            want = _brute_values(t, meta, table, n)
            for name, values in want.items():
                stats = r.stats[f"{table}_n{n}"][name]
                means = _brute_pair_means(values, t["pair"], len(meta["pairs"]))
                for pair, mean in zip(meta["pairs"], means):
                    assert stats[pair].n == sum((t["pair"] == meta["pairs"].index(pair))
                                                & ~np.isnan(values))
                    if np.isnan(mean):
                        assert stats[pair].n == 0 and np.isnan(stats[pair].mean)
                    else:
                        assert stats[pair].mean == pytest.approx(mean)
                        assert stats[pair].lo <= stats[pair].mean + 1e-12 <= stats[pair].hi + 2e-12
                assert r.mean_of_pairs[f"{table}_n{n}"][name] == pytest.approx(
                    _brute_mean_of_pairs(values, t["pair"], len(meta["pairs"])), nan_ok=True)
    # The oracle's other n = 2 metrics were not redrawn; the network's valid share was looked up.
    for metric in ("top_correct_n2", "visible_n2", "net_valid_n2", "ap_pos_n2", "no_positive_n2"):
        assert all(s.n == 0 for s in r.stats[metric]["oracle"].values())
    p = meta["policies"].index("affordance_vp")
    first = t["policy_choice"][:, p, 0]
    valid = [t["net_valid"][e, first[e]] for e in range(len(first))]
    assert r.mean_of_pairs["net_valid_n2"]["affordance_vp"] == pytest.approx(
        _brute_mean_of_pairs(valid, t["pair"], len(meta["pairs"])))


def _brute_bootstrap(differences, pair, rng, resamples):
    """The stratified bootstrap by loops, drawing as `results.stratified_bootstrap` does."""
    groups = {}
    for d, q in zip(differences, pair):
        if not np.isnan(d):
            groups.setdefault(int(q), []).append(d)
    if not groups:
        return np.nan, np.nan, np.nan, 0, 0
    draws = {q: rng.integers(0, len(groups[q]), (resamples, len(groups[q])))
             for q in sorted(groups)}
    stats = []
    for b in range(resamples):
        pair_means = [sum(groups[q][i] for i in draws[q][b]) / len(groups[q])
                      for q in sorted(groups)]
        stats.append(sum(pair_means) / len(pair_means))
    mean = sum(sum(g) / len(g) for g in groups.values()) / len(groups)
    lo, hi = np.percentile(stats, [2.5, 97.5])
    return mean, lo, hi, len(groups), sum(len(g) for g in groups.values())


@pytest.mark.parametrize("n", [2, 3])
def test_paired_differences_are_the_brute_force_stratified_bootstrap(tables, n):
    t, meta = tables
    metric, resamples, num_pairs = f"ap_net_n{n}", 300, len(meta["pairs"])
    got = results.paired_differences(t, meta, metric, rng=5, resamples=resamples)
    values = _brute_values(t, meta, "ap_net", n)
    baselines = [b for b in meta["policies"] if policies.entry(b).role == "baseline"]
    scores = [_brute_mean_of_pairs(values[b], t["pair"], num_pairs) for b in baselines]
    best = baselines[int(np.argmax(scores))]         # the first of equal best
    if n == 2:
        assert best == "random" and values["random"] == pytest.approx(values["top"])
    planners = [p for p in meta["policies"] if policies.entry(p).role == "planner"]
    jobs = [(p, best, "best baseline", values[best]) for p in planners]
    jobs += [(p, "opposite", "opposite", values["opposite"]) for p in planners]
    if n == 2:
        expectation = []
        for e in range(len(t["pair"])):
            others = [t["ap_net"][e, v] for v in range(t["ap_net"].shape[1])
                      if v != t["initial_index"][e] and not np.isnan(t["ap_net"][e, v])]
            expectation.append(sum(others) / len(others))
        jobs.append(("affordance_vp", results.RANDOM_EXPECTATION, results.RANDOM_EXPECTATION,
                     np.array(expectation)))
    assert [(d.policy, d.against, d.comparison) for d in got] == [j[:3] for j in jobs]
    rng = np.random.default_rng(5)
    for d, (policy, _, _, reference) in zip(got, jobs):
        want = _brute_bootstrap(values[policy] - reference, t["pair"], rng, resamples)
        assert (d.mean, d.lo, d.hi, d.pairs, d.episodes) == pytest.approx(want, nan_ok=True)
    by = {(d.policy, d.comparison): d for d in got}
    # The single-episode pair counts as a pair; the empty pair does not; entropy_ig lost pair 0.
    assert by["affordance_vp", "opposite"].pairs == 3
    assert by["entropy_ig", "opposite"].pairs == (2 if n == 2 else 3)
    if n == 3:   # a policy that did not run: no difference
        assert by["task_nbv", "opposite"].pairs == 0 and np.isnan(by["task_nbv", "opposite"].mean)


def test_stratified_bootstrap_of_ties_and_of_nothing():
    pair = np.array([0, 0, 1, 2, 2, 2])
    assert results.stratified_bootstrap(np.full(6, 0.25), pair) == (0.25, 0.25, 0.25, 3, 6)
    nothing = results.stratified_bootstrap(np.full(6, np.nan), pair)
    assert np.isnan(nothing[:3]).all() and nothing[3:] == (0, 0)
    with pytest.raises(ValueError, match="metric 'visible_n2'"):
        results.paired_differences(*random_tables(), "visible_n2")


def test_results_print_and_save_the_frontend_the_exclusions_and_the_pairs_without_rows(
        tables, tmp_path):
    t, meta = tables
    folder = tmp_path
    outcomes.save_outcomes(folder, t, {**meta, "kind": outcomes.KIND})
    r = results.run_benchmark(folder, figure=True, seed=3)
    assert (folder / outcomes.FIGURE).stat().st_size > 10_000
    saved = json.loads((folder / outcomes.RESULTS).read_text())
    assert saved == json.loads(json.dumps(r.to_json()))
    again = results.BenchmarkResults.from_json(saved, outcomes.read_meta(folder))
    assert again.format(3) == r.format(3)
    assert saved["excluded"] == {
        "class1:task1": {"count": 1, "reasons": {"no view under 30 %": 1}, "seeds": [11]},
        "class3:task3": {"count": 2, "reasons": {"no view under 30 %": 1, "render failed": 1},
                         "seeds": [3, 4]}}
    assert saved["paired"]["ap_net_n2"][0] == r.paired["ap_net_n2"][0]._asdict()
    text = r.format(3)
    assert "  class3:task3: 2 (no view under 30 %: 1, render failed: 1)" in text
    headline = text.index("THE HEADLINE, network AP")
    assert headline < text.index("paired differences of the headline (ap_net)") < text.index(
        "seen-grasp AP")
    # The pair without rows prints '-' and the mean of pairs leaves it out.
    n3 = text[text.index("network AP x 100 after n = 3"):]
    line = next(s for s in n3.splitlines() if s.startswith("| Affordance-VP "))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[4] == "-"
    assert float(cells[5]) == pytest.approx(100 * r.mean_of_pairs["ap_net_n3"]["affordance_vp"],
                                            abs=0.05)
    oracle = next(s for s in n3.splitlines() if s.startswith("| oracle"))
    assert {c.strip() for c in oracle.strip("|").split("|")[1:]} == {"-"}


def test_without_a_network_the_network_tables_are_left_out():
    t, meta = random_tables(network=False, proposals="mesh-both", seed=2)
    r = results.summarize(t, meta)
    text = r.format(2)
    assert r.headline == "ap_gt_both" and "network AP" not in text
    assert "THE HEADLINE, seen-grasp AP" in text and "excluded episodes: none" in text
    assert "paired differences of the headline (ap_gt_both)" in text


def test_instrument_checks_against_brute_force():
    t, meta = random_tables(counts=(2, 3, 0), seed=4, excluded=EXCLUDED[:1])
    t["visible_initial"][:] = 0.1
    # Pair 0 holds its bounds; pair 1 does not (its network AP above the one-contact AP).
    for e, pair in enumerate(t["pair"]):
        t["ap_gt_both_initial"][e], t["ap_net_initial"][e], t["ap_gt_initial"][e] = (
            (0.2, 0.5, 0.7) if pair == 0 else (0.1, 0.9, 0.6))
    report = instrument.instrument_checks(t, meta)
    assert report.network and report.bounds_hold is False and report.hidden_holds is True
    assert report.bounds["class0:task0"] == pytest.approx((0.2, 0.5, 0.7))
    assert report.bounds["class1:task1"] == pytest.approx((0.1, 0.9, 0.6))
    assert np.isnan(report.bounds["class2:task2"]).all()
    for table in results.AP_TABLES:
        cells = [v for v in t[table].reshape(-1) if not np.isnan(v)]
        assert report.saturation[table] == pytest.approx(
            (sum(v == 0 for v in cells) / len(cells), sum(v == 1 for v in cells) / len(cells)))
    text = report.format()
    assert "SOME FAIL" in text and "class1:task1: 10.0 <= 90.0 <= 60.0  FAILS" in text
    assert "class1:task1: 1 (no view under 30 %: 1)" in text
    t["ap_net_initial"][t["pair"] == 1] = 0.3
    t["visible_initial"][0] = instrument.MAX_VISIBLE           # not under it
    report = instrument.instrument_checks(t, meta)
    assert report.bounds_hold is True and report.hidden_holds is False
    assert report.max_visible == pytest.approx(instrument.MAX_VISIBLE) and not report.holds


def test_instrument_checks_skip_what_does_not_apply():
    t, meta = random_tables(network=False, proposals="mesh", seed=5)
    meta["settings"]["protocol"] = "paper"
    report = instrument.instrument_checks(t, meta)
    assert report.bounds_hold is None and report.hidden_holds is None and report.holds
    assert np.isnan(report.saturation["ap_net"]).all()
    text = report.format()
    assert "skipped (no network frontend" in text and "skipped (protocol 'paper'" in text


def test_excluded_reasons_are_grouped_without_their_episode_seeds():
    meta = {"pairs": ["pan:pour"], "excluded": [
        {"pair": "pan:pour", "episode": k, "seed": s,
         "reason": f"16 scene draws of pan (seed {s}) had no recorded view"}
        for k, s in ((0, 3), (1, 17))]}
    got = results.excluded_by_pair(meta)["pan:pour"]
    assert got == {"count": 2, "seeds": [3, 17],
                   "reasons": {"16 scene draws of pan (seed ...) had no recorded view": 2}}
