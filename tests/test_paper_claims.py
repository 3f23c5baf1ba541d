"""The paper's stated results (issue 14's 17 claims) as tests of the shipped ARES-C
(``sim/aircraft/ares_c.toml``, calibrated by ``scripts/calibrate_ares_c.py``).

Each claim's number and tolerance is in ``perchlink.reporting.claims`` (its ``criterion``). The claims
the shipped aircraft cannot meet are expected failures with the physical reason (strict: a change
that suddenly meets one is noticed). One reduced claims database per aircraft and session (its nodes
are the full grid's, so the numbers are those of the full table).
"""

from __future__ import annotations

import math

import pytest

from perchlink.reporting.claims import claims_markdown, claims_model, evaluate, measure

#: Claims the shipped aircraft does not meet, and why (the physics that conflicts).
XFAIL: dict[int, str] = {
    3: "T/W = CD0/CL + k CL with the lifting line's k ~0.050 (e A ~6.4): the fast corner of Fig. 9 (alpha -2, "
       "flaperon 0, CL ~0.27) runs ~0.18 once CD0 is high enough for L/D <= 15 at the slow end; lifting the fast "
       "corner's CL (more camber or incidence) moves the thrust minimum below claim 4's 3-4 deg",
    5: "parabolic polar: alpha_min_power = alpha_L0 + sqrt(3) (alpha_min_thrust - alpha_L0); with the thrust "
       "minimum at ~4 deg (claim 4) the flaperon-0 power minimum sits at ~10 deg; 7-9 deg for every flaperon needs "
       "CL* ~0.5, i.e. CD0 ~ k CL*^2 ~ 0.013 and L/D max ~19, which breaks claim 3 (T/W ~ 1/10)",
    11: "the small static margin claims 8/9 need (5-10 % c) makes the pitch-up to 5 deg cost only ~1.4 deg of "
        "ruddervator (ares_c_v1.toml's 27 % margin: 3.5 deg), and the shipped perch's end tail angle (-68 deg, "
        "tuned to v1) moves this aircraft's trim ruddervator by +1.0 deg (about -66.7 deg would hold it)",
    13: "the 60-deg boom rotation shortens the tail arm (pitch damping ~ l_t^2): near critical damping (the small "
        "margin of claims 8/9) the perch's short-period zeta falls 0.96 -> 0.68, claim 14's fall, too much for "
        "'constant damping'",
    15: "the peaks are set by how the maneuver is flown, not by the aircraft: trims fed over 20 s are quasi-static "
        "and alpha overshoots 5 deg by < 0.3 deg on every candidate; only a faster command (the pitch-up within "
        "~5 s, scripts/alpha_peaks_experiment.py) gives peaks near 8 deg",
}

ALL = list(range(1, 18))


@pytest.fixture(scope="session")
def calibrated(_private_cache):
    model = claims_model()  # the shipped default
    meas = measure(model)
    return model, meas, {c.number: c for c in evaluate(meas)}


def test_the_default_is_the_calibrated_aircraft(calibrated):
    from perchlink.geometry.aircraft import default_aircraft_path

    assert calibrated[0].aircraft.source == str(default_aircraft_path())


def _params():
    return [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=XFAIL[n])) if n in XFAIL else n for n in ALL]


@pytest.mark.parametrize("number", _params())
def test_claim(calibrated, number):
    c = calibrated[2][number]
    assert c.passed, f"claim {number} ({c.figure}): {c.text}; criterion: {c.criterion}; perchlink: {c.value}"


def test_every_claim_is_evaluated_and_reported(calibrated):
    model, _, claims = calibrated
    assert sorted(claims) == ALL
    lines = claims_markdown(list(claims.values()), model.aircraft.name)
    assert sum(line.startswith("| ") and not line.startswith("| #") for line in lines) == 17
    assert all(c.figure and c.criterion and c.value for c in claims.values())


def test_level_trim_thrust_is_drag(calibrated):
    """An independent check of the Fig. 9 numbers, in wind axes (the trim solves Eqs. 15-16 in body axes):
    level flight with the thrust inclined eps to the body x axis has D = T cos(alpha + eps) and
    L + T sin(alpha + eps) = W, so T/W = CD / (CL cos(alpha + eps) + CD sin(alpha + eps))."""
    model, _, _ = calibrated
    from perchlink.dynamics.trim import trim

    eps = model.aircraft.propulsion.angle
    for a in (0.0, 4.0, 8.0):
        tp = trim(model, math.radians(a), {"delta_a": math.radians(5.0)})
        ae = tp.alpha + eps
        expect = tp.CD / (tp.CL * math.cos(ae) + tp.CD * math.sin(ae))
        assert tp.thrust_to_weight == pytest.approx(expect, rel=1e-3), (a, tp.thrust_to_weight, expect)


def test_criteria_decide_on_synthetic_numbers(calibrated):
    """The claims' logic on numbers built by hand: a short period split into real roots at -2 deg with
    a slow root creeping toward zero passes claims 8 and 9; a complex pair there fails both."""
    import copy

    _, meas, _ = calibrated
    m = copy.deepcopy(meas)
    split = [{"alpha_deg": -3.0, "trimmable": True, "status": "ok", "pairs": 1, "sp": None, "sp_zeta": math.nan,
              "reals": [-20.0, -0.5]},
             {"alpha_deg": -2.0, "trimmable": True, "status": "ok", "pairs": 1, "sp": None, "sp_zeta": math.nan,
              "reals": [-18.0, -1.5]}]
    m["fig10"] = split + [r for r in m["fig10"] if r["alpha_deg"] >= 0]
    c = {x.number: x for x in evaluate(m)}
    assert c[8].passed and c[9].passed
    for r in split:
        r.update(pairs=2, sp=complex(-8.0, 9.0), sp_zeta=0.66, reals=[])
    c = {x.number: x for x in evaluate(m)}
    assert not c[8].passed and not c[9].passed


def test_claims_page(calibrated, tmp_path):
    """The report's page: one row per claim with its figure, perchlink's number and the mark."""
    from perchlink.reporting.claims import write_claims_page

    model, _, claims = calibrated
    page = write_claims_page(model, tmp_path, list(claims.values())).read_text()
    rows = [r for r in page.splitlines() if r.startswith("| ") and not r.startswith("| #")]
    assert len(rows) == 17
    for c, r in zip(claims.values(), rows):
        assert r.startswith(f"| {c.number} |") and c.figure in r and c.value in r
        assert r.endswith("| pass |") == c.passed and r.endswith("| **FAIL** |") == (not c.passed)
    assert f"{sum(c.passed for c in claims.values())} of 17 hold" in page


def test_v1_meets_claim_11():
    """Claim 11 (Fig. 12: the pitch-up needs much more ruddervator, the perch keeps it) on the first-guess
    ares_c_v1.toml, whose large static margin (25-28 %) makes the pitch-up to 5 deg expensive in
    ruddervator and whose trim the perch's end tail angle (-68 deg) was tuned to. Pinned to v1 because
    the shipped aircraft cannot meet it (XFAIL[11]); this keeps the criterion honest on an aircraft that
    does, and the trend of the perch/pitch-up trims it needs (no simulation: trims along the paths)."""
    c = {x.number: x for x in evaluate(measure(claims_model("ares_c_v1"), simulate_maneuvers=False))}
    assert c[11].passed, c[11].value
