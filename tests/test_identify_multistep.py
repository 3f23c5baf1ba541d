"""Short-period identification from a 3-2-1-1 ruddervator multistep (+1 deg 0.9 s, -1 deg 0.6 s, +1 deg 0.3 s,
-1 deg 0.3 s from 2 s: the steps of scripts/identify_accuracy_table.py's ``3211:1:0.3``), flown by the true model
with the typical sensor noise: compare calls it consistent, the mode is the aircraft's own linear prediction at the
airspeed before the input (the issue's 3 % in wn and 0.05 in zeta), and identify's window holds the whole input and
its free response.

The multistep's long first step speeds the aircraft up by 6-9 % within the window (a doublet's by 1-2 %); the short
period's dimensional derivatives grow with the dynamic pressure, and a fit with constant derivatives read wn
+5.5 % high on ``ares_c_v1`` (every seed over 3 %) and M_de +12..+16 % on the shipped aircraft (compare:
inconsistent). fit_short_period now fits in the flight's time scaled by its airspeed (docs/compare.md).
"""

from __future__ import annotations

import pytest

DESIGN = "3211:1:0.3"
DURATION_S = 8.0  # the multistep ends at 4.2 s; compare's window at 6.2 s


@pytest.fixture(scope="module")
def table(accuracy_table):
    return accuracy_table


@pytest.fixture(scope="module")
def logs(table, model, model_v1, tmp_path_factory):
    d = tmp_path_factory.mktemp("multistep")
    out = {}
    for name, m, seed in (("ares_c", model, 1), ("ares_c", model, 3), ("ares_c_v1", model_v1, 1),
                          ("ares_c_v1", model_v1, 2)):
        out[name, seed] = (m, table.fly(m, d / f"{name}_{seed}.mcap", seed, duration=DURATION_S, design=DESIGN))
    return out


@pytest.mark.parametrize("seed", (1, 3))
def test_multistep_of_the_shipped_aircraft_consistent(table, logs, seed):
    """The lead's case: before, the fit's M_de was +12 / +16 % off (allowed 9-10 %) and compare said inconsistent.
    On this aircraft (static margin 5-10 %) the 1 deg multistep swings alpha by -2.2..+1.3 deg, across the aero
    table's alpha knot at 2 deg where Cm_alpha falls by 18 %, so its wn stays ~4 % under the trim's prediction
    (-4.5 % mean, noise-free -4.4 %; 0.5 deg: -1.7 %): the aircraft's nonlinearity, not the fit's (on ares_c_v1,
    below, it is gone)."""
    m, log = logs["ares_c", seed]
    r = table.identify_first_short_period(m, log)
    assert r["verdict"] == "consistent", r["record"]
    cp = r["control_power"]
    assert abs(cp["rel_error"]) <= cp["allowed_rel"], cp
    assert abs(r["wn_err"]) < 0.07 and abs(r["zeta_err"]) < 0.06, r
    assert r["record"]["t0_s"] < 2.0 and r["record"]["t1_s"] > 6.0  # every step of the input and its free response


@pytest.mark.parametrize("seed", (1, 2))
def test_multistep_within_the_issue_bar(table, logs, seed):
    """On the first-guess ARES-C (static margin 25-28 %: alpha moves less, no table knot crossed), compare's wn
    within 3 % and zeta within 0.05 of the aircraft's own linear prediction (before: +5.5 % mean over seeds 1-5,
    all over 3 %; now +0.2 %, sd 0.7), with an honest 1-sigma and the control power."""
    m, log = logs["ares_c_v1", seed]
    r = table.identify_first_short_period(m, log)
    assert r["verdict"] == "consistent", r["record"]
    assert abs(r["wn_err"]) < 0.03 and abs(r["zeta_err"]) < 0.05, r
    assert abs(r["wn"] - r["wn_pred"]) < 3 * r["wn_sigma"], r
    cp = r["control_power"]
    assert abs(cp["rel_error"]) <= cp["allowed_rel"], cp


def test_identify_window_holds_the_whole_multistep(table, logs):
    """identify (no model) fits one window from before the first step to 2 s after the last (before it ended at
    the last step, 4.1 s, with none of the free response), and finds the same mode within the issue's bar."""
    from perchlink.analysis.survey import survey_log

    m, log = logs["ares_c_v1", 1]
    s = survey_log(log)
    sp = [r for r in s.short_period if r.get("identified")]
    assert len(sp) == 1, s.short_period
    r = sp[0]
    assert r["t0_s"] < 2.0 and r["t1_s"] >= 6.1, r
    p = table.own_prediction(m, log, r["t0_s"])
    assert abs(r["wn_rad_s"] / p.wn - 1.0) < 0.03 and abs(r["zeta"] - p.zeta) < 0.05, (r, p)
