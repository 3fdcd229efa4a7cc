"""Effects the declared model may lack (issue 12, `vidrecon diagnose`).

One module per effect, a plugin: a module of this package with a `LEVEL` (one of LEVELS) is an
effect (`registry()` finds it; no list of names to edit). Each declares
  LEVEL      the level it is tried at,
  detect(ctx, conf) -> Finding | [Finding] | None   (conf: `settings(diagnose conf, name)`),
  apply(finding, state)   what a claimed finding changes for the later levels
             (vidrecon.effects.context.State: tracks, case edits, clock, re-runs),
and its settings table `[<module name>]` in vidrecon/defaults/diagnose.toml. Each states
  SIGNATURE  the residual pattern of the declared model that points to it,
  PARAMS     the parameters it adds (with units),
  a fit      `detect(ctx, conf) -> Finding | None` fitting those parameters to the residual data,
  TEST       how it earns its place: the effect is claimed only when the fitted alternative beats
             the declared model by the criterion below AND its parameters differ from the
             declared values by more than their 95 % interval.

The common criterion (`earns`) is a Bayesian information criterion on the residual sums of
squares with the sample count reduced for serial correlation:

    n_eff = n (1 - rho) / (1 + rho),   rho = lag-1 autocorrelation of the alternative's residuals
    dBIC  = n_eff ln(RSS_declared / RSS_effect) - k ln(n_eff)        (k = parameters added)

and the effect earns its place when dBIC > bic_threshold (default 10: "very strong" evidence,
Kass & Raftery 1995). Tracking noise is serially correlated (slow template/compression drift),
which the n_eff correction keeps from buying parameters; lens distortion uses the calibrate
stage's F-test (independent picks). Thresholds live in vidrecon/defaults/diagnose.toml.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vidrecon.curves import Z95, lag1, n_effective  # noqa: F401 (the effects use them)

from vidrecon.errors import VidreconError

# the levels diagnose tries the effects at, in this order (image first: it changes every later level)
LEVELS = ("image", "timing", "motion", "simulation")


@dataclass
class Finding:
    """An effect claimed (or tested and rejected, `claimed=False`) with its fitted parameters."""

    name: str
    level: str  # image | timing | motion
    params: dict  # name -> {"value", "ci95", "unit"} (or plain values for discrete parameters)
    evidence: dict  # signature statistics, the test and its outcome, residual before/after
    claimed: bool = True
    rerun: list = field(default_factory=list)  # stages re-run to apply it
    apply: dict = field(default_factory=dict)  # what the re-run changes (diagnose reads it)

    def doc(self) -> dict:
        return {
            "name": self.name,
            "level": self.level,
            "params": self.params,
            "evidence": self.evidence,
            "stages_rerun": self.rerun,
        }


def earns(rss0, rss1, n, k, rho, threshold):
    """(dBIC, n_eff, passed) of an alternative with k more parameters (see the module doc)."""
    ne = n_effective(n, rho)
    rss0, rss1 = max(float(rss0), 1e-300), max(float(rss1), 1e-300)
    d = ne * np.log(rss0 / rss1) - k * np.log(ne)
    return float(d), float(ne), bool(d > threshold)


def param(value, std, unit, **extra) -> dict:
    """A fitted parameter with its 95 % interval (normal)."""
    value, std = float(value), float(std)
    return {"value": value, "std": std, "ci95": [value - Z95 * std, value + Z95 * std], "unit": unit, **extra}


def significant(p: dict, declared=0.0) -> bool:
    lo, hi = p["ci95"]
    return not (lo <= declared <= hi)


def rms(x) -> float:
    x = np.asarray(x, float).ravel()
    return float(np.sqrt(np.mean(x * x))) if x.size else 0.0


def white_floor(r) -> float:
    """The white-noise floor (RMS) of a residual series r (n,) or (n, m) (columns separate series, e.g. u
    and v) from its first differences: sqrt(mean(diff^2) / 2) -- a smooth structure hardly shows in
    them. Serially correlated noise biases it (low for rho > 0, high for rho < 0)."""
    r = np.asarray(r, float)
    r = r.reshape(len(r), -1)
    if len(r) < 3:
        return 0.0
    return float(np.sqrt(np.mean(np.diff(r, axis=0) ** 2) / 2))


def structured_residual(r_before, r_after) -> dict:
    """The structured part of a residual before and after an effect: RMS with the white-noise floor
    (`white_floor` of the after residual, the same tracks' noise) removed in quadrature,
    s = sqrt(RMS^2 - floor^2). An after residual at the floor is bounded below by the floor's
    own sampling error (floor^2 sqrt(5 / n): the mean square and the differences' estimate, n
    samples), so the ratio stays finite: `at_floor` says so."""
    r0, r1 = np.asarray(r_before, float).ravel(), np.asarray(r_after, float)
    fl = white_floor(r1)
    r1 = r1.ravel()
    n = max(r1.size, 1)
    s0 = float(np.sqrt(max(rms(r0) ** 2 - fl**2, 0.0)))
    d1 = rms(r1) ** 2 - fl**2
    bound = fl**2 * np.sqrt(5.0 / n)
    s1 = float(np.sqrt(max(d1, bound)))
    return {"before": s0, "after": s1, "white_floor": fl, "at_floor": bool(d1 <= bound),
            "ratio": s0 / max(s1, 1e-300),
            "method": "RMS with the white-noise floor (first differences of the after residual) removed in "
                      "quadrature; an after at the floor is bounded by the floor's sampling error"}


def lsq_covariance(J, r, rho=0.0):
    """Parameter covariance of a least-squares fit: s^2 (J^T J)^-1, s^2 = RSS / (n - p), inflated
    by (1 + rho) / (1 - rho) for serially correlated residuals."""
    n, p = J.shape
    s2 = float(r @ r) / max(1, n - p)
    infl = (1 + np.clip(rho, 0, 0.95)) / (1 - np.clip(rho, 0, 0.95))
    return np.linalg.pinv(J.T @ J) * s2 * infl


def registry(path=None) -> dict:
    """{module name: module} of every effect plugin in this package (a module with a LEVEL),
    ordered by level (LEVELS), then by name. `path`: the package folders to search (default the
    package's __path__; a test adds a folder with a toy effect)."""
    # lazy imports: the effect modules import this one (Finding, earns, param)
    import importlib
    import pkgutil

    found = []
    for m in sorted(pkgutil.iter_modules(list(path or __path__)), key=lambda m: m.name):
        mod = importlib.import_module(f"{__name__}.{m.name}")
        level = getattr(mod, "LEVEL", None)
        if level is None:
            continue  # a helper module (context, ballistic, unexplained), not an effect
        if level not in LEVELS or not all(callable(getattr(mod, f, None)) for f in ("detect", "apply")):
            raise VidreconError(f"{mod.__file__}: an effect needs LEVEL in {LEVELS}, detect(ctx, conf) and "
                                f"apply(finding, state) (LEVEL is {level!r})")
        found.append((LEVELS.index(level), m.name, mod))
    return {name: mod for _, name, mod in sorted(found, key=lambda x: x[:2])}


def at_level(level, path=None) -> dict:
    """{name: module} of the effects tried at `level`."""
    return {n: m for n, m in registry(path).items() if m.LEVEL == level}


def settings(conf: dict, name: str) -> dict:
    """The settings effect `name` sees: the diagnose config's common keys (bic_threshold, g_mps2,
    ...) with its own table [name] on top; an effect without its table is an error naming it."""
    if not isinstance(conf.get(name), dict):
        raise VidreconError(f"vidrecon/defaults/diagnose.toml: no [{name}] table: every effect has its settings "
                            f"table (docs/diagnose.md, adding an effect)")
    return {**{k: v for k, v in conf.items() if not isinstance(v, dict)}, **conf[name]}


def as_list(found) -> list:
    """detect's answer as a list of Findings (None: nothing tested)."""
    if found is None:
        return []
    return [f for f in (found if isinstance(found, list) else [found]) if f is not None]
