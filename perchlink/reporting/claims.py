"""The paper's stated results (issue 14's 17 claims) evaluated on an aircraft: a number and a pass/fail each.

Each claim is measured the way ``perchlink report`` computes the paper's figures (:mod:`.paper`): the
trim sweeps of Fig. 9 (alpha -2..10 deg, flaperon 0/5/10 deg, plus a 0.25-deg sweep for the minima),
the eigenvalues of Eq. (17) at delta_a = 5 deg over alpha -3..10 deg in 0.5-deg steps (Fig. 10), the trims and modes
along the shipped ``perch`` and ``pitch_up`` scenarios (Figs. 12-13) and their open-loop simulations
(Figs. 14-16). The tolerances are stated in each claim's ``criterion`` (the paper gives numbers read
off its figures, so a band of about half a degree or a few tens of percent is what "reproduces" means).

:func:`claims_model` builds a model whose database covers only the slices the claims use (iota 0 and
-5 deg, flaperon 0..10 deg, tail incidence -15..5 deg; alpha, boom angle and ruddervator in full): its
grid nodes are nodes of the shipped [database] grid, and every node the claims read has the same
neighbours (the derived slopes are central differences on the grid), so every number is the same as
with the full table (multilinear look-up inside a cell reads only that cell's corners), at a seventh of
the cases (the calibration search builds one per geometry, the tests one per session).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

#: Database axes (deg: min, max, step) the claims need; nodes coincide with the shipped [database] grid.
#: tail_incidence keeps a node beyond each one used (-10..0 deg): the table's tail lift slope is a central
#: difference along that axis (perchlink.dynamics.derivatives), one-sided at an axis edge.
CLAIM_AXES = {"iota": (-5.0, 0.0, 5.0), "delta_a": (0.0, 10.0, 10.0), "tail_incidence": (-15.0, 5.0, 5.0)}
FIG9_ALPHAS_DEG = tuple(float(a) for a in np.arange(-2.0, 10.01, 1.0))
FIG9_FLAPERONS_DEG = (0.0, 5.0, 10.0)
FIG10_ALPHAS_DEG = tuple(float(a) for a in np.arange(-3.0, 10.01, 0.5))
FINE_ALPHAS_DEG = tuple(float(a) for a in np.arange(-2.0, 12.01, 0.25))


@dataclass
class Claim:
    number: int
    text: str  # what the paper says
    figure: str  # where (figure / section)
    criterion: str  # how perchlink tests it, with the tolerance
    value: str  # perchlink's number(s)
    passed: bool
    numbers: dict = field(default_factory=dict)

    def as_record(self) -> dict:
        return asdict(self)


def claims_model(aircraft=None, *, cache: bool = True):
    """A FlightModel of ``aircraft`` (path or shipped name) with the claims' reduced database (cached
    under ``$PERCHLINK_CACHE/aero_db`` with a ``-claims`` suffix)."""
    from ..aero.database import AeroDatabase, build_database, cache_path
    from ..dynamics.model import FlightModel
    from ..errors import InputError
    from ..geometry.aircraft import load_aircraft, resolve_aircraft

    ac = load_aircraft(resolve_aircraft(aircraft))
    path = cache_path(ac)
    path = path.with_name(path.stem + "-claims.npz")
    db = None
    if cache and path.is_file():
        try:
            db = AeroDatabase.load_for(path, ac)
        except InputError:
            db = None
    if db is None:
        db = build_database(ac, axes=CLAIM_AXES)
        if cache:
            path.parent.mkdir(parents=True, exist_ok=True)
            db.save(path)
    return FlightModel(ac, db)


# ---------------------------------------------------------------- measurements

def _trims(model, alphas_deg, da_deg):
    from ..dynamics.trim import trim

    return [trim(model, math.radians(a), {"delta_a": math.radians(da_deg)}) for a in alphas_deg]


def _argmin_alpha(pts, key) -> float:
    """Alpha (deg) of the minimum of key(point) over trimmable points, refined by a parabola through
    the three samples around it (NaN when the minimum sits at the sweep's edge)."""
    ok = [p for p in pts if p.trimmable]
    if len(ok) < 3:
        return math.nan
    a = np.degrees([p.alpha for p in ok])
    y = np.array([key(p) for p in ok])
    i = int(np.argmin(y))
    if i == 0 or i == len(y) - 1:
        return math.nan
    c = np.polyfit(a[i - 1:i + 2], y[i - 1:i + 2], 2)
    return float(-c[1] / (2 * c[0])) if c[0] > 0 else float(a[i])


def _modes(model, tp):
    from ..dynamics.modes import linear_modes

    return linear_modes(model, tp)[0] if tp.trimmable else []


def _sp(modes):
    return next((m for m in modes if m.name == "short_period"), None)


def _ph(modes):
    return next((m for m in modes if m.name == "phugoid"), None)


def measure(model, *, simulate_maneuvers: bool = True) -> dict:
    """Every number the claims need (SI inside, degrees in the keys that say so)."""
    from ..simulation.scenario import initial_trim, load_scenario, maneuver_trims, resolve_scenario
    from ..simulation.simulator import simulate

    W = model.mass(model.aircraft.default_config())[0] * model.env.g
    out: dict = {"weight_N": W}
    fig9 = {da: _trims(model, FIG9_ALPHAS_DEG, da) for da in FIG9_FLAPERONS_DEG}
    fine = {da: _trims(model, FINE_ALPHAS_DEG, da) for da in FIG9_FLAPERONS_DEG}
    out["fig9"] = {da: [(math.degrees(p.alpha), math.degrees(p.delta_e), p.V, p.thrust_to_weight, p.power)
                        for p in pts if p.trimmable] for da, pts in fig9.items()}
    out["fig9_untrimmable"] = {da: [round(math.degrees(p.alpha), 2) for p in pts if not p.trimmable]
                               for da, pts in fig9.items()}
    out["alpha_min_thrust_deg"] = {da: _argmin_alpha(pts, lambda p: p.thrust) for da, pts in fine.items()}
    out["alpha_min_power_deg"] = {da: _argmin_alpha(pts, lambda p: p.power) for da, pts in fine.items()}
    fig10 = []
    for tp in _trims(model, FIG10_ALPHAS_DEG, 5.0):
        ms = _modes(model, tp)
        fig10.append({"alpha_deg": math.degrees(tp.alpha), "trimmable": tp.trimmable, "status": tp.status,
                      "pairs": sum(1 for m in ms if m.name != "real"),
                      "sp": (_sp(ms).eigenvalues[0] if _sp(ms) else None),
                      "sp_zeta": (_sp(ms).zeta if _sp(ms) else math.nan),
                      "reals": sorted(m.eigenvalues[0].real for m in ms if m.name == "real")})
    out["fig10"] = fig10
    man = {}
    for name in ("perch", "pitch_up"):
        sc = load_scenario(resolve_scenario(name))
        tps = [tp for _, tp in maneuver_trims(model, sc, initial_trim(model, sc))]
        ms = [_modes(model, tp) for tp in tps]
        sps = [_sp(m) for m in ms]
        d = {"V": (tps[0].V, tps[-1].V), "thrust": (tps[0].thrust, tps[-1].thrust),
             "delta_e_deg": (math.degrees(tps[0].delta_e), math.degrees(tps[-1].delta_e)),
             "sp_wn": [s.wn if s else math.nan for s in sps], "sp_zeta": [s.zeta if s else math.nan for s in sps],
             "ph_zeta_end": (_ph(ms[-1]).zeta if _ph(ms[-1]) else math.nan),
             "sp_t_half_end": (sps[-1].t_half if sps[-1] else math.nan)}
        if simulate_maneuvers:
            r = simulate(model, sc, output_rate=20.0)
            alpha = np.degrees(r.column("alpha"))
            h = -r.y[:, 5]
            after = r.t >= sc.maneuver.t_end
            d.update({"alpha_peak_deg": float(alpha.max()), "alpha_final_deg": float(alpha[-1]),
                      "alpha_settled_deg": float(np.mean(alpha[r.t >= r.t[-1] - 10.0])),
                      "overshoot_deg": float(alpha[after].max() - math.degrees(sc.maneuver.alpha_end)),
                      "dh_m": float(h[-1] - h[0]), "dx_m": float(r.y[-1, 4] - r.y[0, 4]),
                      "t_end_s": float(r.t[-1]), "duration_s": sc.duration})
        man[name] = d
    out["maneuvers"] = man
    return out


# ---------------------------------------------------------------- the claims

def _f(x, fmt="{:.2f}") -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def evaluate(meas: dict) -> list[Claim]:
    """The 17 claims from :func:`measure`'s numbers."""
    C = []

    def add(n, text, fig, crit, value, ok, **nums):
        C.append(Claim(n, text, fig, crit, value, bool(ok), nums))

    f9 = meas["fig9"]
    slopes = {}
    mono_v = {}
    for da, rows in f9.items():
        a = np.array([r[0] for r in rows])
        de = np.array([r[1] for r in rows])
        V = np.array([r[2] for r in rows])
        slopes[da] = float(np.polyfit(a, de, 1)[0]) if len(a) > 1 else math.nan
        mono_v[da] = bool(len(V) > 1 and np.all(np.diff(V) < 0))
    mono_de = all(len(r) > 1 and np.all(np.diff([x[1] for x in r]) < 0) for r in f9.values())
    add(1, "more ruddervator deflection to trim at higher angles of attack", "Fig. 9",
        "trim delta_e decreases monotonically with alpha (-2..10 deg) for flaperon 0, 5, 10 deg",
        "d(delta_e)/d(alpha) = " + ", ".join(_f(s) for s in slopes.values()) + " deg/deg", mono_de, slopes=slopes)
    v0 = {da: (rows[0][2], rows[-1][2]) for da, rows in f9.items() if rows}
    add(2, "trim velocity decreases as angle of attack increases", "Fig. 9",
        "trim V decreases monotonically with alpha for flaperon 0, 5, 10 deg",
        "; ".join(f"da {da:g}: {a:.1f} -> {b:.1f} m/s" for da, (a, b) in v0.items()), all(mono_v.values()))
    tw = [r[3] for rows in f9.values() for r in rows]
    unt = sum(len(v) for v in meas["fig9_untrimmable"].values())
    add(3, "all trims at a thrust-to-weight ratio of about 1/10", "Fig. 9, text",
        "every Fig. 9 point trimmable with T/W in 0.067..0.15 (1/10 within a factor 1.5)",
        f"T/W {_f(min(tw) if tw else math.nan, '{:.3f}')}..{_f(max(tw) if tw else math.nan, '{:.3f}')}"
        f" ({unt} untrimmable)", unt == 0 and tw and 0.067 <= min(tw) and max(tw) <= 0.15)
    amt = meas["alpha_min_thrust_deg"]
    add(4, "trim thrust minimum around alpha 3-4 deg for positive flaperon deflections", "Fig. 9",
        "alpha of minimum thrust in 2.5..4.5 deg (3-4 +- 0.5) for flaperon 5 and 10 deg",
        "; ".join(f"da {da:g}: {_f(v)} deg" for da, v in amt.items()),
        all(2.5 <= amt[da] <= 4.5 for da in (5.0, 10.0)), alpha_min_thrust_deg=amt)
    amp = meas["alpha_min_power_deg"]
    add(5, "minimum power between alpha 7 and 9 deg, higher for lower flaperon deflection", "Fig. 9",
        "alpha of minimum power in 6.5..9.5 deg (7-9 +- 0.5) for flaperon 0, 5, 10 deg",
        "; ".join(f"da {da:g}: {_f(v)} deg" for da, v in amp.items()),
        all(6.5 <= v <= 9.5 for v in amp.values()), alpha_min_power_deg=amp)
    f10 = meas["fig10"]
    n_tr = sum(r["trimmable"] for r in f10)
    n_two = sum(r["pairs"] >= 2 for r in f10)
    add(6, "two complex pairs (short period, phugoid) for most trims, alpha -3..10 deg", "Fig. 10 (delta_a 5 deg)",
        "every alpha -3..10 deg trimmable and at least half of them with two complex pairs",
        f"{n_tr}/{len(f10)} trimmable, {n_two} with two pairs; untrimmable: "
        + (", ".join(f"{r['alpha_deg']:g} ({r['status']})" for r in f10 if not r["trimmable"]) or "none"),
        n_tr == len(f10) and n_two >= len(f10) / 2)
    sp_pts = [(r["alpha_deg"], r["sp"].real) for r in f10 if r["sp"] is not None]
    pos = [p for p in sp_pts if p[0] >= 0]
    ok7 = len(pos) >= 2 and pos[-1][1] > pos[0][1]
    add(7, "the short period becomes less stable at higher angles of attack", "Fig. 10",
        "short-period real part at the highest alpha above that at alpha 0",
        f"real part {_f(pos[0][1] if pos else math.nan)} (alpha {_f(pos[0][0] if pos else math.nan, '{:g}')}) -> "
        f"{_f(pos[-1][1] if pos else math.nan)} (alpha {_f(pos[-1][0] if pos else math.nan, '{:g}')}) 1/s", ok7)
    neg = [r for r in f10 if r["alpha_deg"] < 0 and r["trimmable"]]
    no_osc = [r["alpha_deg"] for r in neg if r["pairs"] < 2]
    add(8, "at negative angles of attack the short-period oscillation disappears", "Fig. 10",
        "a trimmable negative alpha (-3..-0.5 deg) with fewer than two complex pairs (the short period split "
        "into real roots)",
        ("no short-period pair at alpha " + ", ".join(f"{a:g}" for a in no_osc)) if no_osc else
        ("short period still complex at negative alpha; zeta " +
         ", ".join(f"{_f(r['sp_zeta'])} at {r['alpha_deg']:g}" for r in neg) if neg else "no negative-alpha trim"),
        bool(no_osc))
    rr = [(r["alpha_deg"], max(r["reals"])) for r in neg if r["reals"]]
    ok9 = len(rr) >= 2 and rr[0][1] > rr[-1][1] and rr[0][1] < 0
    add(9, "one overdamped mode approaches instability (decreasing restoring moment of the wings)", "Fig. 10",
        "real roots at two or more negative alphas, the slowest moving toward zero as alpha decreases (still stable)",
        ("slowest real root " + ", ".join(f"{lam:.3f} at {a:g}" for a, lam in rr) + " 1/s") if rr else
        "no real (overdamped) root at negative alpha", ok9)
    m = meas["maneuvers"]
    pe, pu = m["perch"], m["pitch_up"]
    dV = {k: v["V"][1] - v["V"][0] for k, v in m.items()}
    dT = {k: v["thrust"][1] - v["thrust"][0] for k, v in m.items()}
    add(10, "both maneuvers reduce trim speed and thrust, the pitch-up more", "Fig. 12",
        "dV < 0 and dT < 0 for both, and pitch-up's dV and dT below perch's",
        f"dV perch {dV['perch']:.2f}, pitch-up {dV['pitch_up']:.2f} m/s; dT perch {dT['perch']:.3f}, "
        f"pitch-up {dT['pitch_up']:.3f} N",
        all(v < 0 for v in dV.values()) and all(v < 0 for v in dT.values())
        and dV["pitch_up"] < dV["perch"] and dT["pitch_up"] < dT["perch"])
    dde = {k: v["delta_e_deg"][1] - v["delta_e_deg"][0] for k, v in m.items()}
    add(11, "pitch-up needs much more ruddervator; the perch keeps it nearly unchanged", "Fig. 12",
        "|d delta_e| perch < 1 deg and pitch-up's at least 3 x perch's",
        f"delta_e perch {pe['delta_e_deg'][0]:.2f} -> {pe['delta_e_deg'][1]:.2f}, pitch-up "
        f"{pu['delta_e_deg'][0]:.2f} -> {pu['delta_e_deg'][1]:.2f} deg",
        abs(dde["perch"]) < 1.0 and abs(dde["pitch_up"]) >= 3 * abs(dde["perch"]))
    wn = {k: (v["sp_wn"][0], v["sp_wn"][-1]) for k, v in m.items()}
    add(12, "short-period natural frequency decreases in both maneuvers", "Fig. 13",
        "short-period wn at the end below the start, both maneuvers",
        "; ".join(f"{k}: {a:.2f} -> {b:.2f} rad/s" for k, (a, b) in wn.items()),
        all(b < a for a, b in wn.values()))
    zs = {k: (v["sp_zeta"][0], v["sp_zeta"][-1]) for k, v in m.items()}
    add(13, "the eigenvalues move roughly along lines of constant damping", "Fig. 13",
        "short-period zeta changes by at most 0.15 from start to end of each maneuver",
        "; ".join(f"{k}: zeta {a:.2f} -> {b:.2f}" for k, (a, b) in zs.items()),
        all(abs(b - a) <= 0.15 for a, b in zs.values()))
    add(14, "damping falls as the perch begins (shorter tail moment arm)", "Fig. 13",
        "perch short-period zeta at the end below the start",
        f"perch zeta {zs['perch'][0]:.2f} -> {zs['perch'][1]:.2f}", zs["perch"][1] < zs["perch"][0])
    sim = "alpha_peak_deg" in pe
    if sim:
        add(15, "alpha peaks at 5.5 deg (perch) and 8 deg (pitch-up), settles at 5 deg", "Figs. 14-16",
            "peak perch 5.5 +- 0.5, pitch-up 8 +- 1 deg; both settle (mean of the last 10 s) within 5 +- 0.25 deg",
            f"peak perch {pe['alpha_peak_deg']:.2f}, pitch-up {pu['alpha_peak_deg']:.2f} deg; settled "
            f"{pe['alpha_settled_deg']:.2f} / {pu['alpha_settled_deg']:.2f} deg",
            abs(pe["alpha_peak_deg"] - 5.5) <= 0.5 and abs(pu["alpha_peak_deg"] - 8.0) <= 1.0
            and all(abs(v["alpha_settled_deg"] - 5.0) <= 0.25 for v in (pe, pu)))
        add(16, "the pitch-up response is more highly damped, with more overshoot", "Figs. 14-16",
            "phugoid zeta at the end trim and alpha overshoot after t = 30 s both larger for pitch-up than perch",
            f"phugoid zeta perch {pe['ph_zeta_end']:.3f}, pitch-up {pu['ph_zeta_end']:.3f}; overshoot perch "
            f"{pe['overshoot_deg']:.2f}, pitch-up {pu['overshoot_deg']:.2f} deg",
            pu["ph_zeta_end"] > pe["ph_zeta_end"] and pu["overshoot_deg"] > pe["overshoot_deg"])
        ratio = {k: abs(v["dh_m"]) / max(abs(v["dx_m"]), 1e-9) for k, v in m.items()}
        add(17, "only the phugoid evident in Figs. 14-16; small steady-state altitude change", "Figs. 14-16",
            "short period halves in under 1 s at the end trims (not visible at the figures' scale), both runs "
            "complete, |altitude change| / distance below 0.05",
            "; ".join(f"{k}: SP t_half {v['sp_t_half_end']:.2f} s, dh {v['dh_m']:.1f} m over {v['dx_m']:.0f} m"
                      for k, v in m.items()),
            all(v["sp_t_half_end"] < 1.0 and v["t_end_s"] >= v["duration_s"] - 1e-6 for v in m.values())
            and all(r < 0.05 for r in ratio.values()))
    return C


def evaluate_claims(model, *, simulate_maneuvers: bool = True) -> list[Claim]:
    """The paper's claims on ``model`` (claims 15-17 need the simulations)."""
    return evaluate(measure(model, simulate_maneuvers=simulate_maneuvers))


def claims_markdown(claims: list[Claim], aircraft_name: str = "") -> list[str]:
    """The report page's lines: one table row per claim."""
    n_ok = sum(c.passed for c in claims)
    lines = [f"# The paper's claims{f' on `{aircraft_name}`' if aircraft_name else ''}", "",
             f"{n_ok} of {len(claims)} hold. Criteria and tolerances: `perchlink.reporting.claims`.", "",
             "| # | the paper | figure | criterion | perchlink | |", "|---|---|---|---|---|---|"]
    for c in claims:
        lines.append(f"| {c.number} | {c.text} | {c.figure} | {c.criterion} | {c.value} | "
                     f"{'pass' if c.passed else '**FAIL**'} |")
    return lines


def write_claims_page(model, out_dir: str | Path, claims: list[Claim] | None = None) -> Path:
    claims = claims if claims is not None else evaluate_claims(model)
    p = Path(out_dir) / "claims.md"
    p.write_text("\n".join(claims_markdown(claims, model.aircraft.name)) + "\n")
    return p


__all__ = ["CLAIM_AXES", "Claim", "claims_model", "measure", "evaluate", "evaluate_claims", "claims_markdown",
           "write_claims_page"]
