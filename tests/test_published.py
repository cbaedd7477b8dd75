"""Every figure the README publishes about Table 2 and the roll loop's margins is a
checked fact: closed forms against independent computations, the generated blocks
against a fresh run, and each number in those sections' prose against the commands' JSON.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.signal
from docs_scripts import readme_blocks
from scipy.optimize import brentq

from swarm.analysis.margins.roll import ms_lower_bound_db, roll_loops
from swarm.analysis.paper import HEADLINE, step_settling_time, table
from swarm.model.wind import paper_signal
from swarm.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SECTIONS = {"paper": "## The paper's Table 2 against ours",
            "margins": "## The roll loop's margins"}
# A number in prose: not an exponent (s^2), not part of a name (x3, t-5).
NUMBER = re.compile(r"(?<![\w^.\-])[-+]?\d+(?:\.\d+)?")


@pytest.fixture(scope="module")
def generated():
    gen = readme_blocks.load("paper_tables")
    return gen, gen.results()  # one `swarm paper --json` run (several 20 s simulations)


def _tol(shown: str) -> float:
    """One unit of the last printed digit (and a hair for the float)."""
    decimals = len(shown.split(".")[1]) if "." in shown else 0
    return 10.0**-decimals * (1 + 1e-9)


def _sampled_settling(den: list[float], h: float, band: float = 0.02) -> tuple[float, float]:
    """The grid interval where ``den[-1] / den(s)``'s step response last leaves the band,
    from scipy's sampled step response: independent of the module's matrix exponential."""
    slow = -max(np.roots(den).real)
    t = np.arange(0.0, 30.0 / slow, h)
    _, y = scipy.signal.step(([den[-1]], den), T=t)
    last = np.flatnonzero(np.abs(1.0 - y) > band)[-1]
    return t[last], t[last + 1]


# --- closed forms ----------------------------------------------------------------------------


@pytest.mark.parametrize("den", [[1.0, 15.0, 15.0], [1.0, 5.0, 5.0], [1.0, 5.98, 2.99**2],
                                 [1.0, 0.6, 1.0], [1.0, 3.0, 3.0, 1.0]],
                         ids=["pd_inner", "pd_outer", "ladrc_z", "underdamped", "triple"])
def test_settling_time_is_the_sampled_step_responses(den):
    # Distinct, repeated and complex poles; the underdamped one leaves the band many times.
    lo, hi = _sampled_settling(den, h=1e-4)
    assert lo - 1e-9 <= step_settling_time(den) <= hi + 1e-9


@pytest.mark.slow  # a 2.8 M-sample step response (11 s); [pd_inner] above checks the loop coarser
def test_the_pd_loop_settles_in_3_706_s():
    # s^2 + 15 s + 15 (the README's figure): 3.70580 s, so 3.706 to 3 decimals.
    lo, hi = _sampled_settling([1.0, 15.0, 15.0], h=1e-5)
    assert (lo, hi) == pytest.approx((3.70579, 3.70580), abs=2e-6)
    assert round(step_settling_time([1.0, 15.0, 15.0]), 3) == 3.706


def test_the_printed_analysis_is_the_closed_forms(generated):
    _, res = generated
    a = res["paper"]["analysis"]
    s = load_scenario(ROOT / "scenarios" / "paper_step.toml")
    for name, (kp, kd) in (("outer_pd", (s.controller.position.kp, s.controller.position.kd)),
                           ("inner_pd", (s.controller.pd.kp, s.controller.pd.kd))):
        disc = math.sqrt(kd**2 - 4 * kp)  # both overdamped: real poles
        assert a[name]["poles_rad_s"] == pytest.approx([(-kd + disc) / 2, (-kd - disc) / 2])
        lo, hi = _sampled_settling([1.0, kd, kp], h=1e-4)
        assert lo - 1e-9 <= a[name]["settling_s"] <= hi + 1e-9
    wc = s.controller.ladrc.z.omega_c
    # (s + wc)^2: 1 - y = (1 + wc t) exp(-wc t), monotone: it reaches the band once.
    x = brentq(lambda x: (1 + x) * math.exp(-x) - 0.02, 1.0, 20.0, xtol=1e-14)
    assert a["ladrc_z"]["settling_s"] == pytest.approx(x / wc, rel=1e-9)
    assert a["tilt_limited_accel_mps2"] == pytest.approx(9.81 / math.sqrt(3.0), rel=1e-12)
    assert a["initial_demand_mps2"]["x"] == 5.0 * 2.0
    peaks, m = a["disturbance_peak_mps2"], s.vehicle.mass_kg
    # d's four terms add up to at most 0.2 + 1 + 1 + 0.5 = 2.7, reached as t - 5 -> 0+.
    assert peaks["force/t-5"] == pytest.approx(2.7 / m, rel=1e-6)
    for arg in ("t", "t-5"):
        assert peaks[f"force/{arg}"] == pytest.approx(peaks[f"acceleration/{arg}"] / m)
        assert peaks[f"acceleration/{arg}"] <= 2.7
    t = np.arange(5.0, 20.0, 1e-3)
    assert peaks["acceleration/t"] == pytest.approx(np.abs(paper_signal(t)).max(), rel=1e-9)


@pytest.mark.parametrize(("gm_db", "bound_db"), [(10.0, 3.3018), (6.0, 6.0412)])
def test_the_gain_margin_bound_on_the_sensitivity_peak(gm_db, bound_db):
    # The paper's gain margins: 10 dB is GM = 3.162, 1.4625 = 3.3018 dB; 6 dB is
    # GM = 1.9953, 2.0048 = 6.0412 dB.
    gm = 10 ** (gm_db / 20)
    assert 20 * math.log10(gm / (gm - 1)) == pytest.approx(bound_db, abs=1e-4)
    assert ms_lower_bound_db(gm_db) == pytest.approx(bound_db, abs=1e-4)


def test_the_bound_is_attained_at_the_phase_crossover(generated):
    # L(j wg) = -1/GM there, so |S(j wg)| = GM / (GM - 1) exactly: the bound is tight.
    _, res = generated
    s = load_scenario(ROOT / "scenarios" / "paper_step.toml")
    for m in (res["margins"], res["margins_fast_motor"]):
        loops = roll_loops(s.vehicle, s.controller.ladrc.phi, s.controller.pd.kp,
                           s.controller.pd.kd, s.dt_s, m["motor_tau_s"])
        checked = 0
        for name, cases in loops.items():
            for case, loop in cases.items():
                f = m[name][case]
                if f["gain_margin_db"] is None or not f["stable"]:
                    continue
                s_at = 1.0 / abs(1.0 + complex(loop(1j * f["phase_crossover_rad_s"])))
                assert 20 * math.log10(s_at) == pytest.approx(f["sensitivity_peak_bound_db"],
                                                              abs=1e-6), (name, case)
                assert f["sensitivity_peak_db"] >= f["sensitivity_peak_bound_db"] - 1e-9
                checked += 1
        assert checked >= 4


# --- the generated blocks --------------------------------------------------------------------


def _tokens(text: str) -> tuple[list[str], list[str]]:
    """The words (whitespace-normalised) and the numbers of a block, in order."""
    parts = re.split(r"([-+]?\d+(?:\.\d+)?)", text)
    return [" ".join(p.split()) for p in parts[0::2]], parts[1::2]


def test_the_readme_blocks_are_the_generated_ones(generated):
    gen, res = generated
    for name, body in gen.blocks(res).items():
        shown = readme_blocks.shown(name)
        assert shown is not None, f"no page has the generated {name} block"
        (words, nums), (swords, snums) = _tokens(body), _tokens(shown)
        assert words == swords, f"{name}: the text differs; run python docs/paper_tables.py --write"
        for got, was in zip(nums, snums, strict=True):
            assert abs(float(got) - float(was)) <= _tol(was), (name, got, was)


def test_the_text_table_reads_the_same_from_the_json(generated):
    # `swarm paper` prints table(result), the README table(JSON of it): null is NaN there.
    _, res = generated

    def nan(o):
        if isinstance(o, dict):
            return {k: nan(v) for k, v in o.items()}
        return float("nan") if o is None else o

    assert table(res["paper"]) == table(nan(res["paper"]))
    json.dumps(res["paper"], allow_nan=False)  # strict JSON: no NaN left to print


# --- the prose -------------------------------------------------------------------------------

def _ms(r: dict) -> dict:
    return r["margins"]


def _equal(a: float, b: float) -> float:
    """``a`` where one figure stands for two equal ones (kp = kd = 15), else NaN."""
    return a if a == b else float("nan")


# (section, pattern, one getter per group). A pattern without groups is a formula or a
# name whose digits are not figures. Each must be found; every number in a section's
# prose (outside the generated blocks) must lie inside one of its patterns' matches.
CLAIMS = [
    ("paper", r"kp = (\d+), kd = (\d+): `s\^2 \+ (\d+) s \+ (\d+)`",
     [lambda r: r["paper"]["analysis"]["outer_pd"]["kp"],
      lambda r: r["paper"]["analysis"]["outer_pd"]["kd"],
      lambda r: r["paper"]["analysis"]["outer_pd"]["kd"],
      lambda r: r["paper"]["analysis"]["outer_pd"]["kp"]]),
    ("paper", r"slow pole (-\d+\.\d+) rad/s, (\d+\.\d+) s alone",
     [lambda r: r["paper"]["analysis"]["outer_pd"]["slow_pole_rad_s"],
      lambda r: r["paper"]["analysis"]["outer_pd"]["settling_s"]]),
    ("paper", r"\((\d+\.\d+) s of it under LADRC, (\d+\.\d+) s under PD",
     [lambda r: r["paper"]["readings"][HEADLINE]["ladrc"]["saturation_time_s"],
      lambda r: r["paper"]["readings"][HEADLINE]["pd"]["saturation_time_s"]]),
    ("paper", r"(\d+) % band \((\d+\.\d+) m\) when d starts at (\d+) s",
     [lambda r: r["paper"]["analysis"]["band_pct"],
      lambda r: r["paper"]["analysis"]["band_m"]["y"],
      lambda r: r["paper"]["analysis"]["disturbance_start_s"]]),
    ("paper", r"`\(s \+ (\d+\.\d+)\)\^2` settles in (\d+\.\d+) s, close to the paper's "
              r"(\d+\.\d+) s\s+\((\d+\.\d+) s here\)",
     [lambda r: r["paper"]["analysis"]["ladrc_z"]["omega_c"],
      lambda r: r["paper"]["analysis"]["ladrc_z"]["settling_s"],
      lambda r: r["paper"]["paper"]["ladrc"]["settling_s.z"],
      lambda r: r["paper"]["ladrc"]["settling_s.z"]]),
    ("paper", r"`s\^2 \+ (\d+) s \+ (\d+)` has a slow pole at (-\d+\.\d+) rad/s and settles "
              r"in\s+(\d+\.\d+) s analytically",
     [lambda r: r["paper"]["analysis"]["inner_pd"]["kd"],
      lambda r: r["paper"]["analysis"]["inner_pd"]["kp"],
      lambda r: r["paper"]["analysis"]["inner_pd"]["slow_pole_rad_s"],
      lambda r: r["paper"]["analysis"]["inner_pd"]["settling_s"]]),
    ("paper", r"in (\d+\.\d+) s here, not the paper's (\d+\.\d+) s",
     [lambda r: r["paper"]["pd"]["settling_s.z"],
      lambda r: r["paper"]["paper"]["pd"]["settling_s.z"]]),
    ("paper", r"x's (\d+) m step with kp = (\d+) asks for (\d+) m/s\^2",
     [lambda r: r["paper"]["analysis"]["step_m"]["x"],
      lambda r: r["paper"]["analysis"]["outer_pd"]["kp"],
      lambda r: r["paper"]["analysis"]["initial_demand_mps2"]["x"]]),
    ("paper", r"g tan\((\d+) deg\) = (\d+\.\d+) m/s\^2 the tilt limit allows",
     [lambda r: r["paper"]["analysis"]["tilt_max_deg"],
      lambda r: r["paper"]["analysis"]["tilt_limited_accel_mps2"]]),
    ("paper", r"peak pitch \((\d+\.\d+) deg under\s+LADRC\) is the clamp's doing, not "
              r"(\d+\.\d+) deg",
     [lambda r: r["paper"]["ladrc"]["peak_deg.theta.manoeuvre"],
      lambda r: r["paper"]["paper"]["ladrc"]["peak_deg.theta"]]),
    ("paper", r"gives its\s+(\d+\.\d+)/(\d+\.\d+) deg",
     [lambda r: r["paper"]["paper"]["ladrc"]["peak_deg.theta"],
      lambda r: r["paper"]["paper"]["ladrc"]["peak_deg.phi"]]),
    ("paper", r"alike \((\d+\.\d+) vs (\d+\.\d+) m RMS\); the paper's (\d+\.\d+) vs "
              r"(\d+\.\d+) m",
     [lambda r: r["paper"]["ladrc"]["disturbance_rms_m"],
      lambda r: r["paper"]["pd"]["disturbance_rms_m"],
      lambda r: r["paper"]["paper"]["ladrc"]["disturbance_rms_m"],
      lambda r: r["paper"]["paper"]["pd"]["disturbance_rms_m"]]),
    ("paper", r"m = (\d+\.\d+) kg and\s+peaks at (\d+\.\d+) m/s\^2 \(`force/t`\) and "
              r"(\d+\.\d+) m/s\^2 \(`force/t-5`\), above the (\d+\.\d+) m/s\^2",
     [lambda r: r["paper"]["analysis"]["mass_kg"],
      lambda r: r["paper"]["analysis"]["disturbance_peak_mps2"]["force/t"],
      lambda r: r["paper"]["analysis"]["disturbance_peak_mps2"]["force/t-5"],
      lambda r: r["paper"]["analysis"]["tilt_limited_accel_mps2"]]),
    ("margins", r"`--motor-tau (\d+\.\d+)`\), generated",
     [lambda r: _ms(r)["motor_tau_s"]]),
    ("margins", r"crosses -180 deg", []),
    ("margins", r"`\|L\|` never crosses 1", []),
    ("margins", r"`\|1 \+ L\| = 1 - 1/GM`", []),
    ("margins", r"GM / \(GM - 1\)", []),
    ("margins", r"bound it puts on `Ms` is then (\d+) dB",
     [lambda r: _ms(r)["pd"]["bare"]["sensitivity_peak_bound_db"]]),
    ("margins", r"a (\d+) dB gain margin forces `Ms >= (\d+\.\d+) dB` and (\d+) dB forces\s+"
                r"`Ms >= (\d+\.\d+) dB`, yet the paper reports (\d+) dB and (\d+) dB",
     [lambda r: _ms(r)["paper"]["ladrc"]["gain_margin_db"],
      lambda r: _ms(r)["paper"]["ladrc"]["sensitivity_peak_bound_db"],
      lambda r: _ms(r)["paper"]["pd"]["gain_margin_db"],
      lambda r: _ms(r)["paper"]["pd"]["sensitivity_peak_bound_db"],
      lambda r: _ms(r)["paper"]["ladrc"]["sensitivity_peak_db"],
      lambda r: _ms(r)["paper"]["pd"]["sensitivity_peak_db"]]),
    ("margins", r"\(wc = (\d+), wo = (\d+) rad/s\)\s+leave (\d+\.\d+) deg of phase margin, "
                r"(\d+\.\d+) deg with one sample of delay, and a (\d+) ms motor lag",
     [lambda r: _ms(r)["gains"]["ladrc"]["omega_c"],
      lambda r: _ms(r)["gains"]["ladrc"]["omega_o"],
      lambda r: _ms(r)["ladrc"]["bare"]["phase_margin_deg"],
      lambda r: _ms(r)["ladrc"]["sample_delay"]["phase_margin_deg"],
      lambda r: 1000 * _ms(r)["motor_tau_s"]]),
    ("margins", r"`swarm margins --motor-tau (\d+\.\d+)`: GM (\d+\.\d+) dB, PM (\d+\.\d+) deg,"
                r"\s+Ms (\d+\.\d+) dB",
     [lambda r: r["margins_fast_motor"]["motor_tau_s"],
      lambda r: r["margins_fast_motor"]["ladrc"]["delay_and_motor_lag"]["gain_margin_db"],
      lambda r: r["margins_fast_motor"]["ladrc"]["delay_and_motor_lag"]["phase_margin_deg"],
      lambda r: r["margins_fast_motor"]["ladrc"]["delay_and_motor_lag"][
          "sensitivity_peak_db"]]),
    ("margins", r"\(kp = kd = (\d+), gain crossover (\d+\.\d+) rad/s\) keeps\s+(\d+\.\d+) deg",
     [lambda r: _equal(_ms(r)["gains"]["pd"]["kp"], _ms(r)["gains"]["pd"]["kd"]),
      lambda r: _ms(r)["pd"]["bare"]["gain_crossover_rad_s"],
      lambda r: _ms(r)["pd"]["delay_and_motor_lag"]["phase_margin_deg"]]),
]


def _prose(name: str) -> str:
    """A section of the README or the site, without its heading and generated blocks."""
    pages = [p.read_text() for p in readme_blocks.pages()]
    text = next((t for t in pages if SECTIONS[name] in t), "")
    start = text.index(SECTIONS[name])
    end = text.find("\n## ", start + 1)
    body = text[start + len(SECTIONS[name]):end if end > 0 else None]
    return re.sub(r"<!-- [\w-]+: begin -->.*?<!-- [\w-]+: end -->", "", body, flags=re.S)


@pytest.mark.parametrize("section", sorted(SECTIONS))
def test_every_figure_in_the_prose_is_the_commands(generated, section):
    _, res = generated
    prose = _prose(section)
    covered: list[tuple[int, int]] = []
    for sec, pattern, getters in CLAIMS:
        if sec != section:
            continue
        matches = list(re.finditer(pattern, prose))
        assert matches, f"README's {section} section no longer says: {pattern}"
        for m in matches:
            assert len(getters) == len(m.groups()), pattern
            if not getters:
                covered.append(m.span())
            for k, get in enumerate(getters, start=1):
                shown, value = m.group(k), get(res)
                assert abs(value - float(shown)) <= _tol(shown), (pattern, shown, value)
                covered.append(m.span(k))
    stray = [n.group() for n in NUMBER.finditer(prose)
             if not any(a <= n.start() and n.end() <= b for a, b in covered)]
    assert not stray, f"figures in the README's {section} prose that no test checks: {stray}"


def test_the_proses_claims_hold(generated):
    # What the README says in words, not digits.
    _, res = generated
    p, a = res["paper"], res["paper"]["analysis"]
    assert p["pd"]["settling_s.y"] is None  # "PD's y is still outside its band": null
    assert p["ladrc"]["settling_s.y"] is not None
    alim = a["tilt_limited_accel_mps2"]
    assert a["initial_demand_mps2"]["x"] > alim  # "far beyond"
    # "the clamp's doing": the demand is cut to the tilt limit, and the pitch peaks near
    # it (the attitude loop follows the clamped command with its own lag).
    assert 0.8 * a["tilt_max_deg"] < p["ladrc"]["peak_deg.theta.manoeuvre"] <= a[
        "tilt_max_deg"]
    over = {k for k, v in a["disturbance_peak_mps2"].items() if v > alim}
    assert over == {"force/t", "force/t-5"}  # "neither controller holds x" only there
    m, fast = res["margins"], res["margins_fast_motor"]
    assert not m["ladrc"]["delay_and_motor_lag"]["stable"]  # 20 ms: unstable
    assert fast["ladrc"]["delay_and_motor_lag"]["stable"]
    assert all(f["stable"] for f in m["pd"].values())
    assert m["paper_consistent"] == {"ladrc": False, "pd": False}  # "cannot all hold"
    # "the opposite of its ranking": our PD keeps more phase margin than our LADRC.
    for case in ("bare", "sample_delay"):
        assert m["pd"][case]["phase_margin_deg"] > m["ladrc"][case]["phase_margin_deg"]
    # null is "no crossover": PD's bare loop never reaches -180 deg.
    bare = m["pd"]["bare"]
    assert bare["gain_margin_db"] is None and bare["phase_crossover_rad_s"] is None
    assert bare["sensitivity_peak_bound_db"] == 0.0

