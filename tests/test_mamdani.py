"""The Mamdani engine against scikit-fuzzy's reference membership functions and defuzzifiers."""

import numpy as np
import pytest
import skfuzzy as fuzz

from hil.control.mamdani import DEFUZZ, MF, MamdaniFIS, Rule, Variable

X = np.linspace(-3, 3, 601)


@pytest.mark.parametrize("mf, ref", [
    (MF("tri", (-1, 0, 2)), lambda x: fuzz.trimf(x, [-1, 0, 2])),
    (MF("trap", (-2, -1, 1, 2.5)), lambda x: fuzz.trapmf(x, [-2, -1, 1, 2.5])),
    (MF("trap", (-3, -3, -1, 0)), lambda x: fuzz.trapmf(x, [-3, -3, -1, 0])),
    (MF("gauss", (0.5, 0.7)), lambda x: fuzz.gaussmf(x, 0.5, 0.7)),
])
def test_membership_functions_match_the_reference(mf, ref):
    assert np.allclose(mf(X), ref(X))


def _system(defuzz: str) -> MamdaniFIS:
    err = Variable("e", -1, 1, {"N": MF("tri", (-1, -1, 0)), "Z": MF("tri", (-1, 0, 1)),
                                "P": MF("tri", (0, 1, 1))})
    rate = Variable("de", -1, 1, {"N": MF("trap", (-1, -1, -0.5, 0.2)),
                                  "P": MF("trap", (-0.2, 0.5, 1, 1))})
    out = Variable("u", -2, 2, {"NB": MF("tri", (-2, -2, -0.5)), "Z": MF("tri", (-1, 0, 1)),
                                "PB": MF("tri", (0.5, 2, 2))})
    rules = [Rule((("e", "N"), ("de", "N")), "PB"), Rule((("e", "Z"),), "Z"),
             Rule((("e", "P"), ("de", "P")), "NB"), Rule((("e", "N"), ("de", "P")), "Z")]
    return MamdaniFIS([err, rate], out, rules, defuzz=defuzz, resolution=2001)


def _reference(e: float, de: float, method: str) -> float:
    """The same system by hand with scikit-fuzzy: product AND, min implication, probor."""
    u = np.linspace(-2, 2, 2001)
    mu_e = {"N": fuzz.trimf(np.array([e]), [-1, -1, 0])[0],
            "Z": fuzz.trimf(np.array([e]), [-1, 0, 1])[0],
            "P": fuzz.trimf(np.array([e]), [0, 1, 1])[0]}
    mu_d = {"N": fuzz.trapmf(np.array([de]), [-1, -1, -0.5, 0.2])[0],
            "P": fuzz.trapmf(np.array([de]), [-0.2, 0.5, 1, 1])[0]}
    cons = {"NB": fuzz.trimf(u, [-2, -2, -0.5]), "Z": fuzz.trimf(u, [-1, 0, 1]),
            "PB": fuzz.trimf(u, [0.5, 2, 2])}
    strengths = [(mu_e["N"] * mu_d["N"], "PB"), (mu_e["Z"], "Z"), (mu_e["P"] * mu_d["P"], "NB"),
                 (mu_e["N"] * mu_d["P"], "Z")]
    agg = np.zeros_like(u)
    for w, c in strengths:
        imp = np.fmin(w, cons[c])
        agg = agg + imp - agg * imp
    return float(fuzz.defuzz(u, agg, method))


@pytest.mark.parametrize("method", ["centroid", "mom", "bisector"])
def test_inference_matches_the_reference(method):
    fis = _system(method)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (40, 2))
    ours = fis(e=pts[:, 0], de=pts[:, 1])
    ref = [_reference(e, d, method) for e, d in pts]
    assert np.allclose(ours, ref, atol=4e-3)  # one universe sample for mom and bisector


def test_no_rule_fired_gives_the_middle_and_inputs_are_clipped():
    out = Variable("u", 0, 10, {"A": MF("tri", (0, 1, 2))})
    x = Variable("x", 0, 1, {"L": MF("tri", (0, 0, 0.2))})
    fis = MamdaniFIS([x], out, [Rule((("x", "L"),), "A")])
    assert fis.evaluate(x=0.9) == 5.0
    assert fis.evaluate(x=-5.0) == pytest.approx(fis.evaluate(x=0.0))


@pytest.mark.parametrize("build, message", [
    (lambda: MF("bell", (1, 2)), "unknown membership"),
    (lambda: MF("tri", (2, 1, 3)), "must not decrease"),
    (lambda: Variable("v", 1, 1, {"A": MF("tri", (0, 1, 2))}), "empty"),
    (lambda: MamdaniFIS([Variable("x", 0, 1, {"L": MF("tri", (0, 0, 1))})],
                        Variable("u", 0, 1, {"A": MF("tri", (0, 0, 1))}),
                        [Rule((("x", "H"),), "A")]), "no set 'H'"),
])
def test_bad_definitions_are_named(build, message):
    with pytest.raises(ValueError, match=message):
        build()


# --- the engine's vectorised path against the straightforward formulas, bit for bit -----------

class _Straightforward(MamdaniFIS):
    """Each set by ``MF.__call__``, each rule in turn, every rule aggregated on the universe."""

    def firing(self, **inputs):
        values = {name: np.clip(np.atleast_1d(np.asarray(inputs[name], dtype=float)),
                                var.lo, var.hi) for name, var in self.inputs.items()}
        n = max(v.shape[0] for v in values.values())
        out = np.empty((len(self.rules), n))
        for i, rule in enumerate(self.rules):
            degree = np.ones(n)
            for var, s in rule.when:
                mu = self.inputs[var].sets[s](values[var])
                degree = degree * mu if self.and_op == "prod" else np.minimum(degree, mu)
            out[i] = degree * rule.weight
        return out

    def aggregate(self, **inputs):
        w = self.firing(**inputs)[:, :, None]
        c = self._consequents[:, None, :]
        implied = np.minimum(w, c) if self.implication == "min" else w * c
        if self.aggregation == "probor":
            return 1.0 - np.prod(1.0 - implied, axis=0)
        if self.aggregation == "max":
            return implied.max(axis=0)
        return np.minimum(implied.sum(axis=0), 1.0)


def _random_mf(rng, lo, hi):
    kind = rng.choice(["tri", "trap", "trap_shoulder", "gauss"])
    if kind == "gauss":
        return MF("gauss", (float(rng.uniform(lo, hi)), float(rng.uniform(0.05, 1) * (hi - lo))))
    p = sorted(rng.uniform(lo - 0.3 * (hi - lo), hi + 0.3 * (hi - lo), 4).tolist())
    if kind == "tri":
        return MF("tri", tuple(p[:3]))
    if kind == "trap_shoulder":  # a == b or c == d, as MATLAB's trapmf shoulders
        p = [p[0], p[0], p[2], p[3]] if rng.random() < 0.5 else [p[0], p[1], p[3], p[3]]
    return MF("trap", tuple(p))


def _random_system(rng, **settings):
    inputs = []
    for k in range(int(rng.integers(1, 4))):
        lo = float(rng.uniform(-5, 0))
        hi = lo + float(rng.uniform(0.5, 5))
        inputs.append(Variable(f"x{k}", lo, hi, {f"S{j}": _random_mf(rng, lo, hi)
                                                  for j in range(int(rng.integers(1, 6)))}))
    out = Variable("u", -1.0, 2.0, {f"O{j}": _random_mf(rng, -1.0, 2.0) for j in range(4)})
    rules = []
    for _ in range(int(rng.integers(1, 30))):
        chosen = rng.permutation(len(inputs))[:int(rng.integers(0, len(inputs) + 1))]
        when = tuple((inputs[i].name, str(rng.choice(list(inputs[i].sets)))) for i in chosen)
        weight = float(rng.choice([1.0, 0.0, rng.uniform()]))
        rules.append(Rule(when, str(rng.choice(list(out.sets))), weight))
    res = int(rng.integers(2, 300))
    return (MamdaniFIS(inputs, out, rules, resolution=res, **settings),
            _Straightforward(inputs, out, rules, resolution=res, **settings))


def _random_inputs(rng, fis, n):
    """Inside and outside the universes, on every break-point; some inputs of shape (1,)."""
    kw = {}
    for name, var in fis.inputs.items():
        corners = [p for mf in var.sets.values() for p in mf.params] + [var.lo, var.hi]
        x = np.concatenate([rng.uniform(var.lo - 1, var.hi + 1, n), np.resize(corners, n)])
        kw[name] = x if rng.random() < 0.7 else x[:1]
    return kw


SETTINGS = [dict(and_op=a, implication=i, aggregation=g, defuzz=d)
            for a in ("prod", "min") for i in ("min", "prod")
            for g in ("probor", "max", "sum") for d in DEFUZZ]


@pytest.mark.parametrize("settings", SETTINGS, ids=lambda s: "-".join(s.values()))
def test_vectorised_engine_equals_the_straightforward_formulas(settings):
    rng = np.random.default_rng(SETTINGS.index(settings))
    for _ in range(10):
        fis, ref = _random_system(rng, **settings)
        for n in (1, 1, 40):
            kw = _random_inputs(rng, fis, n)
            assert np.array_equal(fis.firing(**kw), ref.firing(**kw))
            assert np.array_equal(fis.aggregate(**kw), ref.aggregate(**kw))
            assert np.array_equal(fis(**kw), ref(**kw))
        scalars = {name: float(v[0]) for name, v in _random_inputs(rng, fis, 1).items()}
        assert fis.evaluate(**scalars) == ref.evaluate(**scalars)


@pytest.mark.parametrize("aggregation", ["probor", "max", "sum"])
def test_no_rule_fired_aggregates_to_zero(aggregation):
    x = Variable("x", 0, 1, {"L": MF("tri", (0, 0, 0.2)), "H": MF("trap", (0.8, 0.9, 1, 1))})
    out = Variable("u", 0, 10, {"A": MF("tri", (0, 1, 2)), "B": MF("gauss", (5, 1))})
    rules = [Rule((("x", "L"),), "A"), Rule((("x", "H"),), "B"), Rule((("x", "H"),), "A", 0.0)]
    fis = MamdaniFIS([x], out, rules, aggregation=aggregation)
    assert np.array_equal(fis.aggregate(x=[0.5, 0.6]), np.zeros((2, len(fis.universe))))
    assert fis.evaluate(x=0.5) == 5.0


def test_rule_weights_outside_zero_one_are_refused():
    with pytest.raises(ValueError, match="weight"):
        Rule((("x", "L"),), "A", -0.5)


def test_rules_without_terms_fire_fully():
    x = Variable("x", 0, 1, {"L": MF("tri", (0, 0, 1))})
    out = Variable("u", 0, 10, {"A": MF("tri", (0, 1, 2)), "B": MF("trap", (6, 8, 10, 10))})
    for rules in ([Rule((), "A", 0.5)], [Rule((), "B"), Rule((("x", "L"),), "A")]):
        fis, ref = (cls([x], out, rules) for cls in (MamdaniFIS, _Straightforward))
        kw = {"x": np.array([-1.0, 0.0, 0.3, 1.0, 2.0])}
        assert np.array_equal(fis.firing(**kw), ref.firing(**kw))
        assert np.array_equal(fis(**kw), ref(**kw))
