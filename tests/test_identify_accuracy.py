"""Short-period identification on aircraft other than the shipped one: within 3 % in wn and 0.05 in zeta of
the flying aircraft's own linear prediction, and a 20 % smaller tail called inconsistent against the
nominal ARES-C.

Variants are copies of ``sim/aircraft/ares_c.toml`` in a temporary directory: one with the tail's chords
20 % shorter (its own aero database, built in seconds), one 30 % heavier (mass items scaled: the same
aero database). Each flies the first 9 s of the ``doublet`` scenario (the 1 deg doublet at 2 s) with the
typical sensor noise (``perchlink simulate --noise``'s telemetry), two noise seeds each. The reference is
``linear_modes`` of the variant itself at the trim for the true angle of attack before the doublet
(``/sim/state``), not compare's own estimate of the flight condition.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SEEDS = (1, 2)


def variant_file(tmp: Path, name: str, *, tail_scale: float = 1.0, mass_scale: float = 1.0) -> Path:
    text = (ROOT / "sim" / "aircraft" / "ares_c.toml").read_text()
    airfoils = (ROOT / "sim" / "airfoils").as_posix()
    text = text.replace('airfoil_dirs = ["../airfoils"]', f'airfoil_dirs = ["{airfoils}"]')
    text = text.replace('name = "ARES-C"', f'name = "ARES-C {name}"', 1)
    head, *items = text.split("[[mass]]")
    if tail_scale != 1.0:
        pre, rest = head.split('name = "tail"', 1)
        tail, post = rest.split("[boom]", 1)
        tail = re.sub(r"chord_m = ([0-9.]+)", lambda m: f"chord_m = {float(m.group(1)) * tail_scale:.5f}", tail)
        head = pre + 'name = "tail"' + tail + "[boom]" + post
    if mass_scale != 1.0:
        items = [re.sub(r"^mass_kg = ([0-9.]+)", lambda m: f"mass_kg = {float(m.group(1)) * mass_scale:.6f}", p,
                        count=1, flags=re.M) for p in items]
    path = tmp / f"{name}.toml"
    path.write_text("[[mass]]".join([head, *items]))
    return path


@pytest.fixture(scope="module")
def variants(model, tmp_path_factory):
    from perchlink.dynamics import load_model
    from perchlink.dynamics.model import FlightModel
    from perchlink.geometry.aircraft import load_aircraft

    d = tmp_path_factory.mktemp("variants")
    heavy = FlightModel(load_aircraft(variant_file(d, "heavy", mass_scale=1.3)), model.db, model.env)
    return {"tail80": load_model(variant_file(d, "tail80", tail_scale=0.8)), "mass130": heavy}


@pytest.fixture(scope="module")
def logs(variants, tmp_path_factory):
    from perchlink.simulation.scenario import load_scenario, resolve_scenario
    from perchlink.workflows import simulate_to_log

    d = tmp_path_factory.mktemp("variant_logs")
    sc = dataclasses.replace(load_scenario(resolve_scenario("doublet")), duration=9.0)
    out = {}
    for name, m in variants.items():
        for seed in SEEDS:
            out[name, seed] = simulate_to_log(m, sc, d / f"{name}_{seed}.mcap", noise=True, seed=seed)["out"]
    return out


def own_prediction(m, log_path, t0: float):
    from perchlink.dynamics.modes import linear_modes
    from perchlink.dynamics.trim import trim
    from perchlink.recording.reader import read_log

    s = read_log(log_path).arrays("/sim/state")
    pre = (s["t"] >= t0 - 1.0) & (s["t"] <= t0 + 0.5)
    tp = trim(m, float(np.mean(s["alpha"][pre])), {})
    return {x.name: x for x in linear_modes(m, tp)[0]}["short_period"]


@pytest.mark.parametrize("name", ["tail80", "mass130"])
@pytest.mark.parametrize("seed", SEEDS)
def test_short_period_within_3_percent_of_the_flying_aircraft(variants, logs, name, seed):
    from perchlink.analysis.compare import compare_log

    m = variants[name]
    c = compare_log(logs[name, seed], m)
    sp = next(x for x in c.modes if x["name"] == "short_period")
    assert sp["verdict"] == "consistent", (sp, c.disagreements)
    p = own_prediction(m, logs[name, seed], sp["t0_s"])
    i = sp["identified"]
    assert abs(i["wn_rad_s"] / p.wn - 1.0) < 0.03, (i, p)
    assert abs(i["zeta"] - p.zeta) < 0.05, (i, p)
    # the 1-sigma is honest: the error is within 3 sigma
    assert abs(i["wn_rad_s"] - p.wn) < 3 * i["wn_sigma"] + 0.005 * p.wn
    # the ruddervator effectiveness the fit found matches the variant's own
    cp = sp["control_power"]
    assert abs(cp["rel_error"]) <= cp["allowed_rel"], cp


@pytest.mark.parametrize("seed", SEEDS)
def test_smaller_tail_inconsistent_with_the_nominal_model(model, variants, logs, seed):
    """The 20 % smaller tail flown and compared against the shipped ARES-C: the short period says so
    (its ruddervator pitch effectiveness is 15 % lower), not only the trim ruddervator."""
    from perchlink.analysis.compare import compare_log

    c = compare_log(logs["tail80", seed], model)
    assert c.verdict == "inconsistent"
    sp = next(x for x in c.modes if x["name"] == "short_period")
    assert sp["verdict"] == "inconsistent", sp
    assert sp["control_power"]["rel_error"] < -0.10
    assert any("short_period ruddervator pitch effectiveness" in d for d in c.disagreements), c.disagreements
    # its frequency is the small tail's, about 6 % below the nominal prediction, not near the nominal one
    assert -0.10 < sp["wn_rel_error"] < -0.03
    assert any(d.startswith("trim delta_e") for d in c.disagreements)
