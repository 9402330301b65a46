"""Tests for hinf_controller.weights: parsing and validation of H-infinity weighting functions."""

import math
import warnings

import numpy as np
import pytest

from hinf_controller.weights import Weight, WeightError, parse_weight

W_R = 2 * math.pi * 60  # grid frequency
W_LC = 2 * math.pi * 1500  # an LCL resonance, as a caller would compute it
W_B = 2 * math.pi * 100  # bandwidth used by the paper's W_s1
CONSTANTS = {"w_r": W_R, "w_lc": W_LC, "w_res": W_LC, "w_b": W_B}

# The paper's weights, each with the same formula written directly for complex s.
PAPER_WEIGHTS = [
    (
        "50/(s/1e3+1)*(s^2+2*w_r*s+w_r^2)/(s^2+0.002*w_r*s+w_r^2)"
        "*(s^2+2*w_lc*s+w_lc^2)/(s^2+20*w_lc*s+w_lc^2)",
        lambda s: (
            50
            / (s / 1e3 + 1)
            * (s**2 + 2 * W_R * s + W_R**2)
            / (s**2 + 0.002 * W_R * s + W_R**2)
            * (s**2 + 2 * W_LC * s + W_LC**2)
            / (s**2 + 20 * W_LC * s + W_LC**2)
        ),
        5,
    ),
    ("0.01*(s/100+1)/(s/1e6+1)", lambda s: 0.01 * (s / 100 + 1) / (s / 1e6 + 1), 1),
    ("1/(s/3147+1)", lambda s: 1 / (s / 3147 + 1), 1),
    ("1/120", lambda s: 1 / 120 + 0 * s, 0),
    (
        "(s/2+2*pi*100)/(s+1e-3*2*pi*100)",
        lambda s: (s / 2 + 2 * math.pi * 100) / (s + 1e-3 * 2 * math.pi * 100),
        1,
    ),
    ("((s/2+w_b)/(s+1e-3*w_b))^2", lambda s: ((s / 2 + W_B) / (s + 1e-3 * W_B)) ** 2, 2),
]
OMEGAS = [0.0, 1.0, 10.0, W_R, 1e3, W_LC, 1e5, 1e7]


def assert_same_tf(a: Weight, b: Weight) -> None:
    np.testing.assert_allclose(a.num, b.num, rtol=1e-12)
    np.testing.assert_allclose(a.den, b.den, rtol=1e-12)


def rejection(spec, constants=None, name="Ws") -> str:
    """Parse `spec`, expect a WeightError, check it names the weight, and return its message."""
    with pytest.raises(WeightError) as info:
        parse_weight(name, spec, constants)
    message = str(info.value)
    assert message.startswith(f"weight '{name}': "), message
    return message


# ---------------------------------------------------------------------------------------------
# The paper's weights
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("spec, formula, order", PAPER_WEIGHTS)
def test_paper_weight_matches_direct_evaluation(spec, formula, order):
    w = parse_weight("W", spec, CONSTANTS)
    assert w.order == order
    assert w.den[0] == 1.0  # monic
    assert w.tf.isctime() and w.tf.ninputs == 1 and w.tf.noutputs == 1
    assert np.all(np.real(w.tf.poles()) < 0)
    for omega in OMEGAS:
        s = 1j * omega
        expected = complex(formula(s))
        got = complex(w.tf(s))
        assert abs(got - expected) <= 1e-9 * abs(expected), (omega, got, expected)


def test_resonant_factor_peaks_about_1000_at_w_r():
    w = parse_weight("Ws", "(s^2+2*w_r*s+w_r^2)/(s^2+0.002*w_r*s+w_r^2)", CONSTANTS)
    assert abs(w.tf(1j * W_R)) == pytest.approx(1000.0, rel=1e-9)
    assert abs(w.tf(1j * W_R * 2)) < 2  # it is a narrow peak
    assert w.dc_gain == pytest.approx(1.0) and w.high_frequency_gain == pytest.approx(1.0)


def test_weight_helpers_and_text():
    w = parse_weight("Wu", "  0.01*(s/100+1)/(s/1e6+1) ")
    assert w.name == "Wu"
    assert w.text == "0.01*(s/100+1)/(s/1e6+1)"
    assert w.order == 1
    assert w.dc_gain == pytest.approx(0.01)
    assert w.high_frequency_gain == pytest.approx(0.01 * 1e6 / 100)
    np.testing.assert_allclose(w.den, [1.0, 1e6])
    assert parse_weight("Wd", "1/(s/3147+1)").high_frequency_gain == 0.0


def test_pi_is_always_known():
    assert parse_weight("W", "2*pi").dc_gain == pytest.approx(2 * math.pi, rel=1e-15)


def test_weight_is_immutable():
    w = parse_weight("W", "1/(s+1)")
    with pytest.raises(AttributeError):
        w.name = "other"


# ---------------------------------------------------------------------------------------------
# Other specification forms
# ---------------------------------------------------------------------------------------------


def test_num_den_forms_equal_string():
    from_text = parse_weight("Wu", "0.01*(s/100+1)/(s/1e6+1)")
    for spec in (
        {"num": [1e-4, 0.01], "den": [1e-6, 1]},
        ([1e-4, 0.01], [1e-6, 1]),
        [[1e-4, 0.01], [1e-6, 1]],
        (np.array([1e-4, 0.01]), np.array([1e-6, 1.0])),
        {"num": [0, 0, 1e-4, 0.01], "den": [0, 1e-6, 1]},  # leading zeros are trimmed
    ):
        assert_same_tf(parse_weight("Wu", spec), from_text)
    assert parse_weight("Wu", {"num": [1e-4, 0.01], "den": [1e-6, 1]}).text.startswith("num=[")


def test_number_form_equals_string():
    assert_same_tf(parse_weight("Wd", 1 / 120), parse_weight("Wd", "1/120"))
    assert_same_tf(parse_weight("Wd", 3), parse_weight("Wd", "3"))
    assert_same_tf(parse_weight("Wd", np.float64(0.5)), parse_weight("Wd", ".5"))
    assert parse_weight("Wd", {"num": 2, "den": 4}).dc_gain == 0.5
    assert parse_weight("Wd", 1 / 120).order == 0


@pytest.mark.parametrize(
    "text, value",
    [("1", 1.0), ("1.5", 1.5), (".5", 0.5), ("1.", 1.0), ("1e3", 1e3), ("2.5E-4", 2.5e-4)],
)
def test_number_literals(text, value):
    assert parse_weight("W", text).dc_gain == value


# ---------------------------------------------------------------------------------------------
# Precedence and associativity
# ---------------------------------------------------------------------------------------------


def test_unary_minus_binds_looser_than_power():
    w = parse_weight("W", "-s^2/(s+1)^2")
    np.testing.assert_array_equal(w.num, [-1.0, 0.0, 0.0])
    np.testing.assert_array_equal(w.den, [1.0, 2.0, 1.0])
    assert parse_weight("W", "-2^2").dc_gain == -4.0


def test_division_chain_is_left_associative():
    # 2/(s+1)/(s+2) == 2/((s+1)(s+2)), not 2*(s+2)/(s+1).
    w = parse_weight("W", "2/(s+1)/(s+2)")
    assert w.order == 2
    np.testing.assert_allclose(w.num, [2.0])
    np.testing.assert_allclose(w.den, [1.0, 3.0, 2.0])
    for s in (0.5j, 3j, 40j):
        assert complex(w.tf(s)) == pytest.approx(2 / ((s + 1) * (s + 2)), rel=1e-12)
    assert parse_weight("W", "8/4/2").dc_gain == 1.0
    assert parse_weight("W", "10-2-3").dc_gain == 5.0


def test_power_is_right_associative_and_double_star_is_a_synonym():
    assert parse_weight("W", "2^3^2").dc_gain == 512.0
    assert parse_weight("W", "2**3**2").dc_gain == 512.0
    assert_same_tf(parse_weight("W", "1/(s**2+2*s+1)"), parse_weight("W", "1/(s+1)^2"))
    assert parse_weight("W", "(s+1)^0").dc_gain == 1.0


def test_products_and_sums():
    w = parse_weight("W", "(3*s + 2*-1 + 5)/(s*s + 2*s + 1)")  # (3s+3)/(s+1)^2
    np.testing.assert_allclose(w.num, [3.0, 3.0])
    np.testing.assert_allclose(w.den, [1.0, 2.0, 1.0])


def test_sum_over_identical_denominators_keeps_order():
    # Exactly equal denominators are shared instead of multiplied together.
    w = parse_weight("W", "1/(s+1) + 1/(s+1)")
    assert w.order == 1
    assert w.dc_gain == 2.0
    # No other cancellation is attempted.
    assert parse_weight("W", "(s+1)/(s+1)").order == 1


def test_accepts_light_damping_and_wide_pole_spread():
    assert parse_weight("W", "1/(s^2+0.002*w_r*s+w_r^2)", CONSTANTS).order == 2
    assert parse_weight("W", "1/((s+1e-3)*(s/1e7+1))").order == 2
    assert parse_weight("W", "(s+1)^40/(s+2)^40").order == 40


# ---------------------------------------------------------------------------------------------
# Rejections
# ---------------------------------------------------------------------------------------------


def test_rejects_improper():
    assert "not proper (numerator degree 1 > denominator degree 0)" in rejection("s+1")
    assert "not proper" in rejection({"num": [1, 0, 0], "den": [1, 1]})


def test_rejects_unstable():
    message = rejection("1/(s-1)")
    assert "unstable" in message and "s = 1 " in message and "right half-plane" in message
    assert "1±2j" in rejection("1/(s^2-2*s+5)")


@pytest.mark.parametrize(
    "spec, pole",
    [
        ("1/s", "s = 0 "),
        ("1/s^2", "s = 0 "),
        ("1/(s*(s+1))", "s = 0 "),
        ("(s+1)/(s^2+w_r^2)", "±376.991j"),
        ("1/((s^2+w_r^2)^2*(s+1))", "±376.991j"),  # repeated: perturbed by the root finder
        ("1/(s+1e-20)/(s+1)", "s = 0 "),  # numerically zero next to the pole at -1
    ],
)
def test_rejects_imaginary_axis_poles_with_advice(spec, pole):
    message = rejection(spec, CONSTANTS)
    assert pole in message
    assert "imaginary axis" in message
    assert "H-infinity synthesis cannot handle" in message
    assert "s + 1e-3*w" in message


@pytest.mark.parametrize(
    "spec",
    [
        {"num": [1.0], "den": [1.0, float("nan")]},
        {"num": [float("inf")], "den": [1.0, 1.0]},
        ([1.0], [float("-inf"), 1.0]),
        float("nan"),
        float("inf"),
    ],
)
def test_rejects_non_finite_coefficients(spec):
    assert "not finite" in rejection(spec)


@pytest.mark.parametrize(
    "spec, reason",
    [
        ("1e300/(1e-300*s+1)", "numerator coefficient inf is not finite"),
        ("(1e200*s+1)^2/(1e200*s+1)^2", "numerator coefficient nan is not finite"),
        ({"num": [1e300], "den": [1e-300, 1.0]}, "coefficients overflow"),
    ],
)
def test_rejects_coefficients_that_overflow_without_a_numpy_warning(spec, reason):
    """Scaling the denominator monic overflows: the WeightError says so, and numpy does not
    warn first (under ``-W error`` its RuntimeWarning came instead of the WeightError)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert reason in rejection(spec)


def test_rejects_non_finite_constant():
    message = rejection("1/(s+w_bad)", {**CONSTANTS, "w_bad": float("nan")})
    assert "'w_bad'" in message and "not finite" in message
    assert "not finite" in rejection("1/(s+w_r)", {"w_r": math.inf})
    assert "not finite" in rejection("1e999")
    # An unused bad constant does not break an unrelated weight.
    assert parse_weight("W", "1/(s+w_r)", {"w_r": W_R, "w_bad": math.nan}).order == 1


@pytest.mark.parametrize(
    "spec, reason",
    [
        ("((s+1", "unbalanced parentheses: '(' at position 2 is never closed"),
        ("(s+1))", "unbalanced parentheses: ')' at position 6"),
        ("(s+1 2)", "expected ')' to close '(' at position 1, found '2' at position 6"),
        ("s+*2", "found '*' at position 3"),
        ("2 3", "unexpected '3' at position 3"),
        ("s+", "expression ends"),
        ("", "empty expression"),
        ("   \t", "empty expression"),
        ("2s", "malformed number '2s' at position 1"),
        ("1.2.3", "malformed number '1.2.3'"),
        ("1/(s+1)@", "unexpected character '@' at position 8"),
    ],
)
def test_rejects_malformed(spec, reason):
    assert reason in rejection(spec)


def test_rejects_unknown_identifier_and_lists_known_names():
    message = rejection("1/(s+w_x)", CONSTANTS)
    assert "unknown identifier 'w_x' at position 6" in message
    for known in ("s", "pi", "w_r", "w_lc", "w_b"):
        assert known in message
    assert "unknown identifier 'exp'" in rejection("exp(-s)")


@pytest.mark.parametrize(
    "spec",
    [
        "__import__('os').system('touch {marker}')",
        "s.__class__",
        "s.__class__.__bases__",
        "eval('1')",
        "exec",
        "(lambda: 0)",
        "[1][0]",
        "1; import os",
        "{marker}",
    ],
)
def test_rejects_code_injection(spec, tmp_path):
    marker = tmp_path / "pwned"
    rejection(spec.format(marker=marker))
    assert not marker.exists()


def test_rejects_division_by_zero_polynomial():
    assert "division by a zero polynomial at position 2" in rejection("1/(s-s)")
    assert "division by a zero polynomial" in rejection("s/(2*s - s - s + 0)/(s+1)")


def test_rejects_identically_zero():
    assert "identically zero" in rejection("0")
    assert "identically zero" in rejection("(s-s)/(s+1)")
    assert "identically zero" in rejection({"num": [0.0], "den": [1.0]})
    assert "denominator is identically zero" in rejection({"num": [1.0], "den": [0.0, 0.0]})


@pytest.mark.parametrize(
    "spec, reason",
    [
        ("1/(s+1)^0.5", "exponent 0.5 at position 9 is not a non-negative integer"),
        ("s^0.5", "not a non-negative integer"),
        ("1/(s+1)^-1", "must be a non-negative integer literal, found '-'"),
        ("1/(s+1)^(2)", "must be a non-negative integer literal, found '('"),
        ("1/(s+1)^w_r", "must be a non-negative integer literal, found 'w_r'"),
        ("(s+1)^1000", "exceeds the maximum of 40"),
        ("1/((s+1)^2)^21", "gives order 42, more than the maximum of 40"),
        ("1/(s+1)^2^6", "evaluates to 64, more than the maximum of 40"),
        ("1/((s+1)^20*(s+1)^21)", "order 41 exceeds the maximum of 40"),
    ],
)
def test_rejects_bad_exponents_and_excessive_order(spec, reason):
    assert reason in rejection(spec, CONSTANTS)


def test_rejects_deep_nesting_without_recursion_error():
    assert "nested more than" in rejection("(" * 500 + "1" + ")" * 500)
    assert "nested more than" in rejection("-" * 5000 + "1")
    assert "nested more than" in rejection("1" + "^1" * 2000)
    assert "longer than" in rejection("1+" * 10_000 + "1")


@pytest.mark.parametrize(
    "spec, reason",
    [
        (None, "unsupported specification"),
        (True, "boolean"),
        (1 + 2j, "unsupported specification"),
        ([1, 2, 3], "unsupported specification"),
        ([1, 2], "numerator must be a list"),  # ambiguous: bare numbers are not (num, den)
        ({"num": [1]}, "exactly the keys 'num' and 'den'"),
        ({"num": [1], "den": [1], "dt": 0}, "exactly the keys 'num' and 'den'"),
        ({"num": ["1"], "den": [1]}, "numerator coefficient '1' is not a real number"),
        ({"num": [1], "den": "s+1"}, "denominator must be a list"),
        ({"num": [1], "den": []}, "denominator coefficient list is empty"),
        ({"num": [1j], "den": [1]}, "is not a real number"),
    ],
)
def test_rejects_bad_spec_types(spec, reason):
    assert reason in rejection(spec)


def test_rejects_bad_constants():
    assert "reserved" in rejection("1/(s+1)", {"s": 1.0})
    assert "reserved" in rejection("1/(s+1)", {"pi": 3.0})
    assert parse_weight("W", "pi", {"pi": math.pi}).dc_gain == math.pi
    assert "not an identifier" in rejection("1/(s+1)", {"w r": 1.0})
    assert "is not a real number" in rejection("1/(s+w)", {"w": "377"})
    with pytest.raises(TypeError):
        parse_weight(3, "1")
