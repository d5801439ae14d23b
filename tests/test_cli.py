"""The ``baarda`` command (baarda.cli.main): the seed ch. 6.3 regression as ``adjust
design.json`` (summary numbers against a dense numpy computation), circles from CSV against the
engine and scipy, exit codes, a batch, the Monte Carlo progress bar, ``--html``, ``--url``
against a live server, and the installed console script."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import least_squares

from app.adapters.points import point_covariance
from app.catalog import catalog_model
from baarda.cli import main
from schemas.catalog import PointCovariance
from schemas.design import LINEAR_DESIGN_EXAMPLE
from tests.live_server import live_server

T = np.array([-1.0, 1.0, 2.0, 14.0])
Y = np.array([0.1271, 1.8932, 3.0604, 10.9139])
SIGMA, DELTA0 = 0.5, 4.0
DESIGN = {"design_matrix": np.c_[np.ones(4), T].tolist(), "observations": Y.tolist(),
          "covariance": {"sigma": SIGMA}, "parameter_names": ["intercept", "slope"],
          "options": {"delta0": DELTA0}}

ANGLES = np.linspace(0.0, 2 * np.pi, 9)[:-1]
NOISE = np.array([[0.01, -0.004], [0.0, 0.012], [-0.008, 0.003], [0.004, -0.01],
                  [0.006, 0.007], [-0.012, 0.0], [0.002, -0.006], [-0.003, 0.009]])
POINTS = np.c_[1.0 + 2.0 * np.cos(ANGLES), -0.5 + 2.0 * np.sin(ANGLES)] + NOISE
SIGMAS = np.array([0.01, 0.02, 0.01, 0.015, 0.01, 0.03, 0.01, 0.02])
NUMBER = r"(-?[\d.]+(?:e[-+]?\d+)?)"


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def seed_oracle():
    """Dense Gauss–Markov of the seed's line (σ0² = 1 for the theoretical values)."""
    A = np.c_[np.ones(4), T]
    W = np.eye(4) / SIGMA**2
    Ninv = np.linalg.inv(A.T @ W @ A)
    x = Ninv @ A.T @ W @ Y
    v = A @ x - Y
    Qvv = SIGMA**2 * np.eye(4) - A @ Ninv @ A.T
    r = np.diag(Qvv @ W)
    return {"x": x, "std": np.sqrt(np.diag(Ninv)), "s2": v @ W @ v / 2, "v": v, "r": r,
            "z": -v / np.sqrt(np.diag(Qvv)), "mdb": DELTA0 * SIGMA / np.sqrt(r),
            "mu": np.sqrt((1 - r) / r)}


def extreme(out, label):
    m = re.search(re.escape(label) + r"\s+" + NUMBER + r"\s+(\d+)\s+(\S+)\s+(\S+)", out)
    assert m, f"no line {label!r} in\n{out}"
    return float(m.group(1)), int(m.group(2)), m.group(3), m.group(4)


@pytest.fixture()
def design_json(tmp_path):
    path = tmp_path / "design.json"
    path.write_text(json.dumps(DESIGN))
    return path


def write_csv(path, points, sigmas=None):
    lines = ["# circle, σ per point in column s" if sigmas is not None else "# a circle",
             "x,y,s" if sigmas is not None else "x, y"]
    for i, p in enumerate(points):
        row = [repr(float(c)) for c in p] + ([repr(float(sigmas[i]))] if sigmas is not None
                                             else [])
        lines.append(", ".join(row) + ("  # first" if i == 0 else ""))
    path.write_text("\n".join(lines) + "\n\n")
    return path


def geometric_circle(points, sigmas):
    def f(p):
        return (np.hypot(points[:, 0] - p[0], points[:, 1] - p[1]) - p[2]) / sigmas
    return least_squares(f, [0.0, 0.0, 1.0], xtol=1e-15, ftol=1e-15, gtol=1e-15).x


def test_adjust_prints_the_seed_summary_numbers(capsys, design_json):
    o = seed_oracle()
    code, out, _ = run(capsys, "adjust", design_json)
    assert code == 0
    s2 = float(re.search(r"σ̂0² = " + NUMBER, out).group(1))
    assert s2 == pytest.approx(o["s2"], rel=1e-5)
    assert s2 == pytest.approx(0.7168, abs=1e-4)                   # seed (6.28), squared
    assert re.search(r"redundancy R = 2\b", out)
    assert "F(2, inf) test accepted" in out
    for i, name in enumerate(("intercept", "slope")):
        m = re.search(rf"^\s+{name}\s+{NUMBER}\s+{NUMBER}\s+{NUMBER}", out, re.M)
        assert float(m.group(1)) == pytest.approx(o["x"][i], rel=1e-7)
        assert float(m.group(2)) == pytest.approx(o["std"][i], rel=1e-3)
        assert float(m.group(3)) == pytest.approx(o["std"][i] * np.sqrt(o["s2"]), rel=1e-3)
    value, at, _, ok = extreme(out, "maximal residual |v|")
    assert (value, at) == (pytest.approx(np.abs(o["v"]).max(), rel=1e-5),
                           int(np.abs(o["v"]).argmax()))
    value, at, threshold, ok = extreme(out, "minimal redundancy number")
    assert (value, at, threshold, ok) == (pytest.approx(o["r"].min(), rel=1e-5), 3, "0.1",
                                          "NO")
    value, at, _, ok = extreme(out, "maximal test statistic |z|")
    assert (value, at, ok) == (pytest.approx(np.abs(o["z"]).max(), rel=1e-5), 3, "yes")
    value, at, _, _ = extreme(out, "largest minimal detectable bias")
    assert (value, at) == (pytest.approx(o["mdb"].max(), rel=1e-5), 3)
    value, at, threshold, ok = extreme(out, "maximal sensitivity factor")
    assert (value, at, threshold, ok) == (pytest.approx(o["mu"].max(), rel=1e-5), 3, "10",
                                          "yes")
    assert "verdict: weak" in out
    assert "flagged groups (the outlier test rejects): none" in out


def test_adjust_json_is_the_response_document(capsys, design_json):
    code, out, _ = run(capsys, "adjust", design_json, "--json")
    assert code == 0
    doc = json.loads(out)
    o = seed_oracle()
    np.testing.assert_allclose(doc["parameters"]["values"], o["x"], rtol=1e-12)
    np.testing.assert_allclose([d["redundancy_number"] for d in doc["diagnostics"]], o["r"],
                               rtol=1e-10)
    np.testing.assert_allclose([d["test_statistic"] for d in doc["diagnostics"]], o["z"],
                               rtol=1e-10)


def test_snooping_flag_removes_a_blunder(capsys, tmp_path):
    t = np.arange(8.0)
    y = 1.0 + 0.5 * t + np.array([0.01, -0.02, 0.0, 0.015, 0.8, -0.01, 0.02, -0.005])
    path = tmp_path / "line.json"
    path.write_text(json.dumps({"design_matrix": np.c_[np.ones(8), t].tolist(),
                                "observations": y.tolist(), "covariance": {"sigma": 0.02}}))
    code, out, _ = run(capsys, "adjust", path, "--snooping")
    assert code == 0
    assert re.search(r"data snooping: removed groups 4 \(z = ", out)
    # the final estimate is the fit of the seven others
    keep = np.arange(8) != 4
    x = np.linalg.lstsq(np.c_[np.ones(8), t][keep], y[keep], rcond=None)[0]
    m = re.search(rf"^\s+x1\s+{NUMBER}", out, re.M)
    assert float(m.group(1)) == pytest.approx(x[0], rel=1e-7)


def test_fit_circle_csv_json_equals_the_engine_and_scipy(capsys, tmp_path):
    csv = write_csv(tmp_path / "points.csv", POINTS)
    code, out, _ = run(capsys, "fit", "circle2d", csv, "--sigma", "0.01", "--json")
    assert code == 0
    doc = json.loads(out)
    _, fit = catalog_model("circle2d")
    engine = fit(POINTS, point_covariance(PointCovariance(sigma=0.01), 8, 2))
    np.testing.assert_allclose(doc["parameters"]["values"], engine.values, rtol=1e-12)
    np.testing.assert_allclose(doc["parameters"]["std"], engine.std, rtol=1e-12)
    assert doc["variance_factor"]["estimate"] == pytest.approx(
        engine.variance_factor.estimate, rel=1e-12)
    np.testing.assert_allclose(doc["parameters"]["values"],
                               geometric_circle(POINTS, np.full(8, 0.01)), atol=1e-9)


def test_sigmas_column_by_name_weights_each_point(capsys, tmp_path):
    csv = write_csv(tmp_path / "weighted.csv", POINTS, SIGMAS)
    code, out, _ = run(capsys, "fit", "circle2d", csv, "--sigmas-column", "s", "--json")
    assert code == 0
    doc = json.loads(out)
    ref = geometric_circle(POINTS, SIGMAS)
    np.testing.assert_allclose(doc["parameters"]["values"], ref, atol=1e-9)
    omega = np.sum(((np.hypot(*(POINTS - ref[:2]).T) - ref[2]) / SIGMAS) ** 2)
    assert doc["variance_factor"]["omega"] == pytest.approx(omega, rel=1e-6)
    code, summary, _ = run(capsys, "fit", "circle2d", csv, "--sigmas-column", "2")
    assert code == 0
    r = float(re.search(rf"circle\.radius\s+{NUMBER}", summary).group(1))
    assert r == pytest.approx(ref[2], rel=1e-7)


def test_batch_of_files_with_progress(capsys, tmp_path):
    a = write_csv(tmp_path / "a.csv", POINTS)
    b = write_csv(tmp_path / "b.csv", POINTS + np.array([5.0, 0.0]))
    code, out, err = run(capsys, "fit", "circle2d", a, b, "--sigma", "0.01", "--json",
                         "--progress")
    assert code == 0
    docs = json.loads(out)
    va, vb = (np.array(docs[str(p)]["parameters"]["values"]) for p in (a, b))
    np.testing.assert_allclose(vb - va, [5.0, 0.0, 0.0], atol=1e-9)   # shifted by (5, 0)
    assert "2/2 100%" in err


def test_batch_goes_on_after_a_failing_file(capsys, tmp_path):
    a = write_csv(tmp_path / "a.csv", POINTS)
    bad = write_csv(tmp_path / "bad.csv", POINTS[:2])
    code, out, err = run(capsys, "fit", "circle2d", bad, a, "--sigma", "0.01")
    assert code == 1
    assert "error 422 not_enough_observations" in err and "at points:" in err
    assert "verdict: ok" in out


@pytest.mark.parametrize("argv, message", [
    (["fit", "circle2d", "missing.csv"], "no such file"),
    (["fit", "hyperbola", "x.csv"], "invalid choice"),
    (["frobnicate"], "invalid choice"),
    (["adjust"], "required"),
    (["fit", "circle2d", "--sigma", "1", "--sigmas-column", "2", "x.csv"], "not allowed"),
])
def test_usage_errors_exit_2(capsys, argv, message):
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert message in err


def test_input_file_errors_exit_2(capsys, tmp_path, design_json):
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y\n1,2\n3,oops\n")
    code, _, err = run(capsys, "fit", "circle2d", bad)
    assert (code, "bad.csv:3: not a number: 'oops'" in err) == (2, True)
    code, _, err = run(capsys, "fit", "sphere3d", write_csv(tmp_path / "c.csv", POINTS))
    assert (code, "expected 3 coordinate columns" in err) == (2, True)
    broken = tmp_path / "broken.json"
    broken.write_text("{\"design_matrix\": [[1]],")
    code, _, err = run(capsys, "adjust", broken)
    assert (code, "invalid JSON" in err) == (2, True)
    code, _, err = run(capsys, "fit", "circle2d", bad, design_json, "--html", tmp_path / "r")
    assert code == 2
    code, _, err = run(capsys, "adjust", design_json, "--seed", "3")
    assert (code, "--ransac" in err) == (2, True)


@pytest.mark.parametrize("argv, message", [
    (["fit", "circle2d", "p.csv", "--sigma", "-1"], "--sigma: must be a finite number > 0"),
    (["fit", "circle2d", "p.csv", "--sigma", "nan"], "--sigma: must be a finite number > 0"),
    (["adjust", "d.json", "--alpha", "1.5"], "--alpha: must lie in (0, 1)"),
    (["adjust", "d.json", "--max-removals", "-1"], "--max-removals: must be at least 0"),
    (["check", "monte-carlo", "d.json", "--samples", "0"], "--samples: must be at least 1"),
    (["adjust", "d.json", "--fail-on", "bad"], "invalid choice"),
    (["network", "n.json", "--solver", "qr"], "invalid choice"),
])
def test_bad_option_values_are_usage_errors_exit_2(capsys, argv, message):
    """Refused while parsing, before any file is read or anything is estimated."""
    code, out, err = run(capsys, *argv)
    assert (code, out) == (2, "")
    assert message in err


def test_estimation_problems_exit_1_with_code_detail_and_path(capsys, tmp_path, design_json):
    request = tmp_path / "points.json"          # σ < 0 inside a request: the service's 422
    request.write_text(json.dumps({"points": POINTS.tolist(), "covariance": {"sigma": -1}}))
    code, out, err = run(capsys, "fit", "circle2d", request)
    assert code == 1
    assert "error 422 invalid_covariance" in err
    assert "at covariance.sigma:" in err
    assert out == ""
    code, out, err = run(capsys, "fit", "circle2d", request, "--json")
    assert code == 1
    problem = json.loads(out)
    assert (problem["code"], problem["errors"][0]["path"]) == ("invalid_covariance",
                                                               "covariance.sigma")
    typo = tmp_path / "typo.json"
    typo.write_text(json.dumps({**DESIGN, "observation": [1.0]}))
    code, _, err = run(capsys, "adjust", typo)
    assert (code, "validation_error" in err, "at observation:" in err) == (1, True, True)


def test_design_summary_has_the_redundancy_numbers(capsys, tmp_path):
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(LINEAR_DESIGN_EXAMPLE))
    code, out, _ = run(capsys, "design", "linear", path)
    assert code == 0
    value, at, _, ok = extreme(out, "minimal redundancy number")
    assert (value, at, ok) == (pytest.approx(seed_oracle()["r"].min(), rel=1e-5), 3, "NO")


def test_monte_carlo_with_progress_bar(capsys, design_json):
    code, out, err = run(capsys, "check", "monte-carlo", design_json, "--samples", 40,
                         "--seed", 7, "--progress")
    assert code == 0
    assert "samples: 40 used of 40 done (40 requested" in out
    assert "seed 7" in out
    assert "Monte Carlo [" in err and "40/40 100%" in err
    code, out, err = run(capsys, "check", "monte-carlo", design_json, "--samples", 1)
    assert (code, "at samples:" in err) == (1, True)


def test_html_report(capsys, tmp_path):
    csv = write_csv(tmp_path / "points.csv", POINTS)
    target = tmp_path / "report.html"
    code, out, err = run(capsys, "fit", "circle2d", csv, "--sigma", "0.01", "--html", target)
    assert code == 0
    html = target.read_text()
    assert "<html" in html.lower() and "fit circle2d" in html
    assert f"wrote {target}" in err
    saved = tmp_path / "doc.json"
    code, out, _ = run(capsys, "fit", "circle2d", csv, "--sigma", "0.01", "--json")
    saved.write_text(out)
    again = tmp_path / "again.html"
    code, _, _ = run(capsys, "report", saved, "--html", again)
    assert code == 0 and "<html" in again.read_text().lower()


@pytest.mark.slow  # a live server with its worker pool
def test_url_mode_gives_the_local_answers(capsys, tmp_path, design_json):
    csv = write_csv(tmp_path / "points.csv", POINTS)
    with live_server() as url:
        _, remote_json, _ = run(capsys, "adjust", design_json, "--json", "--url", url)
        _, remote_text, _ = run(capsys, "fit", "circle2d", csv, "--sigma", "0.01", "--url",
                                url)
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps({"points": POINTS.tolist(), "covariance": {"sigma": -1}}))
        code, _, err = run(capsys, "fit", "circle2d", bad, "--url", url)
        assert (code, "invalid_covariance" in err) == (1, True)
    _, local_json, _ = run(capsys, "adjust", design_json, "--json")
    _, local_text, _ = run(capsys, "fit", "circle2d", csv, "--sigma", "0.01")
    assert json.loads(remote_json) == json.loads(local_json)
    assert remote_text == local_text
    code, _, err = run(capsys, "adjust", design_json, "--url", url, "--timeout", "5")
    assert (code, "connection_error" in err) == (1, True)


def test_help_and_version(capsys):
    code, out, _ = run(capsys, "--help")
    assert code == 0 and "usage: baarda" in out and "monte" in out.lower()
    code, out, _ = run(capsys, "--version")
    assert code == 0 and out.startswith("baarda ")


def test_console_script_is_installed(tmp_path, design_json):
    script = Path(sys.executable).parent / "baarda"
    assert script.exists(), f"{script} is missing: reinstall with pip install -e ."
    done = subprocess.run([script, "adjust", design_json, "--json"], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["variance_factor"]["estimate"] == pytest.approx(
        seed_oracle()["s2"], rel=1e-12)


def test_propagate_area_summary_against_the_shoelace_formula(capsys, tmp_path):
    V = np.array([[0.0, 0.0], [4.0, 0.0], [5.0, 3.0], [2.0, 5.0], [-1.0, 2.0]])
    path = tmp_path / "polygon.json"
    path.write_text(json.dumps({"vertices": V.tolist(), "covariance": {"sigma": 0.1}}))
    code, out, _ = run(capsys, "propagate", "area", path)
    assert code == 0
    x, y = V.T
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    # ∂A/∂x_i = (y_{i+1} − y_{i−1})/2, ∂A/∂y_i = (x_{i−1} − x_{i+1})/2
    J = np.c_[np.roll(y, -1) - np.roll(y, 1), np.roll(x, 1) - np.roll(x, -1)].ravel() / 2
    assert float(re.search(rf"value: {NUMBER}", out).group(1)) == pytest.approx(area)
    std = float(re.search(rf"std: \[{NUMBER}\]", out).group(1))
    assert std == pytest.approx(0.1 * np.linalg.norm(J), rel=1e-3)


def test_fail_on_gates_on_the_verdict(capsys, tmp_path, design_json):
    """The regression's leverage point makes it weak (r = 0.025 < 0.1, the oracle); a 30σ
    blunder makes it suspect: --fail-on exits 3 at or beyond its level, after the summary."""
    assert seed_oracle()["r"].min() < 0.1
    code, out, err = run(capsys, "adjust", design_json, "--fail-on", "weak")
    assert code == 3 and "verdict: weak" in out
    assert "verdict weak (--fail-on weak)" in err
    code, out, _ = run(capsys, "adjust", design_json, "--fail-on", "suspect")
    assert code == 0 and "verdict: weak" in out
    blunder = tmp_path / "blunder.json"
    y = Y.copy()
    y[1] += 30 * SIGMA
    blunder.write_text(json.dumps({**DESIGN, "observations": y.tolist()}))
    code, _, err = run(capsys, "adjust", blunder, "--fail-on", "suspect")
    assert (code, "verdict suspect" in err) == (3, True)
    code, _, _ = run(capsys, "adjust", blunder, "--fail-on", "suspect", "--json")
    assert code == 3
    code, _, _ = run(capsys, "adjust", blunder)               # no gate: the verdict is printed
    assert code == 0


LEVELLING = {"dimension": 1,
             "points": [{"name": "A", "coordinates": [100.0], "fixed": True},
                        {"name": "B", "coordinates": [101.2]},
                        {"name": "C", "coordinates": [103.0]},
                        {"name": "D", "coordinates": [99.9]}],
             "observations": [
                 {"type": "height_difference", "from": "A", "to": "B", "value": 1.2351,
                  "std": 0.001},
                 {"type": "height_difference", "from": "B", "to": "C", "value": 1.7665,
                  "std": 0.0012},
                 {"type": "height_difference", "from": "C", "to": "D", "value": -3.124,
                  "std": 0.001},
                 {"type": "height_difference", "from": "D", "to": "A", "value": 0.1234,
                  "std": 0.0008},
                 {"type": "height_difference", "from": "A", "to": "C", "value": 3.0022,
                  "std": 0.0015}]}


def test_network_command_prints_the_heights_of_a_weighted_least_squares(capsys, tmp_path):
    """A levelling network with A fixed: heights and their σ from numpy's weighted least
    squares of the five height differences."""
    path = tmp_path / "levelling.json"
    path.write_text(json.dumps(LEVELLING))
    names = ["B", "C", "D"]
    A = np.zeros((5, 3))
    l, s = np.empty(5), np.empty(5)
    for i, o in enumerate(LEVELLING["observations"]):
        for sign, p in ((-1, o["from"]), (1, o["to"])):
            if p != "A":
                A[i, names.index(p)] += sign
        l[i] = o["value"] + (100.0 if o["from"] == "A" else 0) - (100.0 if o["to"] == "A" else 0)
        s[i] = o["std"]
    W = np.diag(1 / s**2)
    Ninv = np.linalg.inv(A.T @ W @ A)
    h = Ninv @ A.T @ W @ l
    code, out, _ = run(capsys, "network", path)
    assert code == 0, out
    for name, height, std in zip(names, h, np.sqrt(np.diag(Ninv)), strict=True):
        m = re.search(rf"^  {name}\s+\[{NUMBER}\]\s+\[{NUMBER}\]", out, re.M)
        assert m, out
        assert float(m.group(1)) == pytest.approx(height, abs=1e-6)     # 10 digits printed
        assert float(m.group(2)) == pytest.approx(std, rel=2e-3)        # 3 digits printed
    v = A @ h - l
    assert re.search(rf"Ω = vᵀWv = {NUMBER}", out).group(1) == f"{v @ W @ v:.6g}"
    code, out, _ = run(capsys, "network", path, "--json", "--solver", "sparse")
    doc = json.loads(out)
    assert doc["solver"]["path"] == "sparse"
    np.testing.assert_allclose([p["coordinates"][0] for p in doc["points"][1:]], h, atol=1e-9)
    code, _, _ = run(capsys, "network", path, "--snooping", "--fail-on", "weak")
    assert code in (0, 3)


def test_report_takes_the_request_for_the_picture(capsys, tmp_path):
    """``baarda report`` of a saved answer: with the request (``--request`` or a
    {"result", "request"} file) the report has the picture of the points; without, not."""
    request = {"points": POINTS.tolist(), "covariance": {"sigma": 0.01}}
    req = tmp_path / "request.json"
    req.write_text(json.dumps(request))
    code, out, _ = run(capsys, "fit", "circle2d", req, "--json")
    assert code == 0
    result = tmp_path / "result.json"
    result.write_text(out)
    for argv in (["report", result, "--request", req, "--html", tmp_path / "a.html"],
                 ["report", result, "--html", tmp_path / "b.html"]):
        assert run(capsys, *argv)[0] == 0
    both = tmp_path / "both.json"
    both.write_text(json.dumps({"result": json.loads(out), "request": request}))
    assert run(capsys, "report", both, "--html", tmp_path / "c.html")[0] == 0
    assert run(capsys, "report", both, "--request", req)[0] == 2     # two requests: refused
    with_picture = [(tmp_path / f"{n}.html").read_text() for n in "abc"]
    assert ['id="geometry-picture"' in h for h in with_picture] == [True, False, True]


def test_help_is_fast_and_imports_no_heavy_module():
    """``baarda --help`` parses without pydantic, numpy or httpx (lazy imports) and the CLI's
    copies of the model names are the contract's."""
    from baarda import cli, client
    from schemas.catalog import CATALOG_POINT_MODEL_NAMES

    assert cli.CATALOG_POINT_MODEL_NAMES == CATALOG_POINT_MODEL_NAMES
    assert cli.MOTION_OPERATIONS == client.MOTION_OPERATIONS
    probe = ("import sys, time; t = time.perf_counter(); from baarda.cli import main\n"
             "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
             "print(sorted(m for m in ('pydantic', 'numpy', 'httpx', 'scipy') "
             "if m in sys.modules)); print(time.perf_counter() - t, file=sys.stderr)")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          timeout=60, cwd=Path(__file__).resolve().parents[1])
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]"


def test_units_of_the_request_are_printed_next_to_the_values(capsys, tmp_path):
    o = seed_oracle()
    path = tmp_path / "units.json"
    path.write_text(json.dumps({**DESIGN, "options": {**DESIGN["options"], "units": {
        "parameters": {"intercept": "mm", "slope": "mm/K"}, "observations": "mm"}}}))
    code, out, _ = run(capsys, "adjust", path)
    assert code == 0
    for i, (name, unit) in enumerate((("intercept", "mm"), ("slope", "mm/K"))):
        u = re.escape(unit)
        m = re.search(rf"^\s+{name}\s+{NUMBER} {u}\s+{NUMBER} {u}\s+{NUMBER} {u}$", out, re.M)
        assert m, out
        assert float(m.group(1)) == pytest.approx(o["x"][i], rel=1e-7)
        assert float(m.group(2)) == pytest.approx(o["std"][i], rel=1e-3)
    m = re.search(r"largest minimal detectable bias\s+" + NUMBER + " mm", out)
    assert float(m.group(1)) == pytest.approx(o["mdb"].max(), rel=1e-5)
    assert re.search(r"maximal test statistic \|z\|\s+" + NUMBER + r"\s+3\s", out)
    design = tmp_path / "design.json"
    design.write_text(json.dumps(DESIGN))
    code, plain, _ = run(capsys, "adjust", design)
    assert " mm" not in plain and "[mm]" not in plain


def test_network_points_name_the_length_unit_only_when_given():
    from baarda import summary

    points = [{"name": "B", "coordinates": [101.5], "std": [0.0012]}]
    assert summary._network_points(points, "m")[0].split() == [
        "point", "fixed", "coordinates", "[m]", "std", "[m]", "ellipse", "a,", "b", "[m],",
        "azimuth"]
    assert "[" not in summary._network_points(points)[0]


def test_network_points_show_the_fixed_axes_of_partly_fixed_points():
    from baarda import summary

    points = [{"name": n, "fixed": f, "coordinates": [1.0, 2.0, 3.0], "std": [0.0] * 3}
              for n, f in (("A", True), ("B", ["x", "y"]), ("C", ["z"]), ("D", False))]
    rows = [line.split()[:2] for line in summary._network_points(points)[1:]]
    assert rows == [["A", "yes"], ["B", "x,"], ["C", "z"], ["D", "[1,"]]
    assert "x, y" in summary._network_points(points)[2]


def test_units_flag_prints_the_units_next_to_the_values(capsys, tmp_path, design_json):
    """``--units`` puts ``options.units`` into the request: by parameter name, for every
    parameter, or as the JSON object; its keys replace those of the request's units."""
    o = seed_oracle()

    def parameter_line(out, name, unit):
        u = re.escape(unit)
        m = re.search(rf"^\s+{name}\s+{NUMBER} {u}\s+{NUMBER} {u}\s+{NUMBER} {u}$", out, re.M)
        assert m, out
        return float(m.group(1)), float(m.group(2))

    code, out, _ = run(capsys, "adjust", design_json, "--units",
                       "parameters.intercept=mm, parameters.slope=mm/K,observations=mm")
    assert code == 0
    for i, (name, unit) in enumerate((("intercept", "mm"), ("slope", "mm/K"))):
        x, std = parameter_line(out, name, unit)
        assert (x, std) == (pytest.approx(o["x"][i], rel=1e-7), pytest.approx(o["std"][i],
                                                                               rel=1e-3))
    m = re.search(r"largest minimal detectable bias\s+" + NUMBER + " mm", out)
    assert m and float(m.group(1)) == pytest.approx(o["mdb"].max(), rel=1e-5)
    code, out, _ = run(capsys, "adjust", design_json, "--units",
                       '{"parameters": "m", "observations": "m"}')
    assert code == 0
    assert parameter_line(out, "slope", "m")[0] == pytest.approx(o["x"][1], rel=1e-7)
    # the request's own units: --units observations=m replaces only the observations' unit
    own = tmp_path / "units.json"
    own.write_text(json.dumps({**DESIGN, "options": {**DESIGN["options"], "units": {
        "parameters": {"intercept": "mm", "slope": "mm/K"}, "observations": "mm"}}}))
    code, out, _ = run(capsys, "adjust", own, "--units", "observations=m")
    assert code == 0
    parameter_line(out, "slope", "mm/K")
    assert re.search(r"largest minimal detectable bias\s+" + NUMBER + " m ", out), out
    # a catalog fit from CSV and a design take it too
    csv = write_csv(tmp_path / "c.csv", POINTS)
    code, out, _ = run(capsys, "fit", "circle2d", csv, "--sigma", "0.01", "--units",
                       "parameters=m")
    assert code == 0 and re.search(rf"^\s+r\s+{NUMBER} m\s", out, re.M), out
    planned = tmp_path / "planned.json"
    planned.write_text(json.dumps(LINEAR_DESIGN_EXAMPLE))
    code, out, _ = run(capsys, "design", "linear", planned, "--units", "observations=cm")
    assert code == 0 and re.search(r"largest minimal detectable bias\s+" + NUMBER + " cm",
                                   out), out


@pytest.mark.parametrize("spec, message", [
    ("parameters", "expected KEY=UNIT"),
    ("observations=", "expected KEY=UNIT"),
    ("degrees=m", "KEY is parameters, parameters.NAME or observations"),
    ("parameters=m,parameters.r=mm", "not both"),
    ("{\"parameters\": ", "not a JSON object"),
    ("[\"m\"]", "expected KEY=UNIT"),
    (",", "no unit given"),
])
def test_bad_units_are_usage_errors_exit_2(capsys, spec, message):
    code, out, err = run(capsys, "adjust", "d.json", "--units", spec)
    assert (code, out) == (2, "")
    assert "--units" in err and message in err


@pytest.mark.parametrize("command", [["fit"], ["adjust"], ["network"], ["design"]])
def test_units_flag_is_offered_where_a_summary_has_units(capsys, command):
    code, out, _ = run(capsys, *command, "--help")
    assert code == 0 and "--units KEY=UNIT" in out and "parameters.NAME=UNIT" in out
