"""Weighting functions for H-infinity synthesis, typed as text in the paper's notation.

This module turns a user-supplied weighting function such as::

    50/(s/1e3+1)*(s^2+2*w_r*s+w_r^2)/(s^2+0.002*w_r*s+w_r^2)

into a validated SISO, continuous-time :class:`control.TransferFunction`
wrapped in a :class:`Weight`.  Weights may also be given as a real number
(a constant weight) or as numerator/denominator coefficient lists.

Expressions are read by a small tokenizer and recursive-descent parser that
evaluates them directly to a ratio of polynomials; nothing the user types is
ever passed to ``eval``, ``exec`` or a symbolic-math package.  The grammar is::

    expr   := term (('+' | '-') term)*
    term   := unary (('*' | '/') unary)*
    unary  := ('+' | '-') unary | power
    power  := atom (('^' | '**') exponent)?
    exponent := NUMBER (('^' | '**') exponent)?     (non-negative integer)
    atom   := NUMBER | 's' | NAME | '(' expr ')'

so power binds tighter than unary minus (``-s^2`` is ``-(s^2)``) and is
right-associative, while ``+ - * /`` are left-associative.

Every weight is checked to be finite, non-zero, proper and strictly stable,
because the mixed-sensitivity augmentation used by H-infinity synthesis
requires stable, proper weights.  The module does not import ``rclpy``.
"""

from __future__ import annotations

import functools
import math
import numbers
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["MAX_ORDER", "POLE_RTOL", "Weight", "WeightError", "parse_weight"]

#: Largest denominator degree (and largest exponent) accepted in a weight.
MAX_ORDER = 40

#: A pole ``p`` counts as being on the imaginary axis when
#: ``Re(p) > -POLE_RTOL * |p|``, i.e. when its damping ratio is below this value.
#: Repeated imaginary-axis poles come out of the root finder perturbed by up to
#: ``sqrt(eps) * |p|``, so the tolerance must be well above that.
POLE_RTOL = 1e-6
# Also on the axis: poles closer to it than this fraction of the largest pole magnitude,
# since roots are only accurate to about eps * max|p|.
_SCALE_RTOL = 1e-12

# Longest accepted expression and deepest parenthesis/unary nesting; both keep the
# recursive parser far away from Python's recursion limit.
_MAX_TEXT_LENGTH = 10_000
_MAX_DEPTH = 100

_NUMBER_RE = re.compile(r"(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_WORD_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.")
_OPERATORS = ("**", "+", "-", "*", "/", "^", "(", ")")
_WHITESPACE = frozenset(" \t\r\n")


class WeightError(ValueError):
    """A weighting function could not be parsed or is unusable for synthesis.

    The message always starts with ``"weight '<name>': "`` followed by the
    reason, so it can be shown to the user as is.
    """


@dataclass(frozen=True)
class Weight:
    """A validated weighting function.

    Parameters
    ----------
    name : str
        Name of the weight (for example ``'Ws'``), used in messages and reports.
    text : str
        Human-readable form of the specification the weight was built from.
    numerator, denominator : tuple of float
        Coefficients, highest power first, the denominator monic. The ratio is
        proper and all its poles lie strictly in the left half-plane.
    tf : control.TransferFunction
        The same as a SISO, continuous-time transfer function (built on first use).

    Examples
    --------
    >>> w = parse_weight('Wu', '0.01*(s/100+1)/(s/1e6+1)')
    >>> w.order
    1
    >>> round(w.dc_gain, 6), round(w.high_frequency_gain, 6)
    (0.01, 100.0)
    """

    name: str
    text: str
    numerator: tuple[float, ...]
    denominator: tuple[float, ...]

    @functools.cached_property
    def tf(self):
        """The weight as a :class:`control.TransferFunction`."""
        # python-control takes seconds to import: parsing and checking a weight does not need it.
        import control

        return control.tf(self.num, self.den)

    @property
    def num(self) -> np.ndarray:
        """Numerator coefficients, highest power first."""
        return np.array(self.numerator, dtype=float)

    @property
    def den(self) -> np.ndarray:
        """Denominator coefficients, highest power first (monic)."""
        return np.array(self.denominator, dtype=float)

    @property
    def order(self) -> int:
        """Number of states of the weight (degree of the denominator)."""
        return len(self.den) - 1

    @property
    def dc_gain(self) -> float:
        """Gain at s = 0 (finite because the weight is stable)."""
        return float(self.num[-1] / self.den[-1])

    @property
    def high_frequency_gain(self) -> float:
        """Limit of the gain as s goes to infinity (0 if strictly proper)."""
        num, den = self.num, self.den
        return float(num[0] / den[0]) if len(num) == len(den) else 0.0


def parse_weight(name: str, spec, constants: Mapping[str, float] | None = None) -> Weight:
    """Build a validated weighting function from a user specification.

    Parameters
    ----------
    name : str
        Name of the weight, e.g. ``'Ws'``; every error message starts with it.
    spec : str, float, int, mapping or 2-tuple
        The weighting function, in one of these forms:

        * an expression in ``s`` in the paper's notation, e.g.
          ``'(s/2+w_b)/(s+1e-3*w_b)'``.  It may use numbers (``1``, ``1.5``,
          ``.5``, ``1e3``, ``2.5E-4``), the Laplace variable ``s``, ``pi``, the
          names in `constants`, ``+ - * /``, unary ``+``/``-``, parentheses and
          ``^`` (or ``**``) with a non-negative integer literal exponent;
        * a real number, giving a constant weight;
        * a mapping ``{'num': [...], 'den': [...]}`` or a 2-tuple (or 2-list)
          ``(num, den)`` of coefficient sequences, highest power first.
    constants : mapping of str to float, optional
        Named real constants usable in expressions, e.g. ``{'w_r': 2*pi*60}``.
        ``pi`` is always defined; ``s`` cannot be redefined.

    Returns
    -------
    Weight
        The weight, with a SISO continuous-time transfer function whose
        denominator is monic.

    Raises
    ------
    WeightError
        If the expression is malformed (the message gives the 1-based position
        and the offending token), uses an unknown name, divides by a zero
        polynomial or uses a bad exponent; or if the resulting weight has a
        non-finite coefficient, is identically zero, is improper, has order
        above `MAX_ORDER`, or has a pole that is not strictly in the left
        half-plane.
    TypeError
        If `name` is not a string.

    Notes
    -----
    The expression is evaluated as a ratio of polynomials without cancelling
    common factors, so ``(s+1)/(s+1)`` yields a first-order weight.  The only
    simplification is exact: when two terms being added or subtracted have
    identical denominator coefficients, the denominator is not squared.
    Leading coefficients are trimmed only when they are exactly zero.

    A pole ``p`` is accepted when ``Re(p) < -(POLE_RTOL*|p| + 1e-12*max|p|)``
    (damping ratio above ``POLE_RTOL``, and not negligibly small next to the
    largest pole) and the denominator coefficients are all positive, a
    necessary condition for stability that catches poles exactly on the
    imaginary axis even when they are repeated.

    Examples
    --------
    >>> import math
    >>> w_r = 2 * math.pi * 60
    >>> ws = parse_weight('Ws', '50/(s/1e3+1)*(s^2+2*w_r*s+w_r^2)/(s^2+0.002*w_r*s+w_r^2)',
    ...                   {'w_r': w_r})
    >>> ws.order
    3
    >>> round(float(abs(ws.tf(1j * w_r)) / abs(50 / (1j * w_r / 1e3 + 1))), 3)
    1000.0
    >>> parse_weight('Wd', 1 / 120).order
    0
    >>> wd = parse_weight('Wd', {'num': [1], 'den': [2, 1000]})
    >>> wd.num.tolist(), wd.den.tolist()
    ([0.5], [1.0, 500.0])
    >>> parse_weight('Ws', '1/s')  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    hinf_controller.weights.WeightError: weight 'Ws': pole at s = 0 is on ... the imaginary axis ...
    """
    if not isinstance(name, str):
        raise TypeError(f"weight name must be a str, got {type(name).__name__}")

    if isinstance(spec, str):
        names = _checked_constants(name, constants)
        num, den = _Parser(name, spec, names).parse()
        text = " ".join(spec.split())
    elif isinstance(spec, bool):
        # bool is an int subclass; True as a weight is almost surely a mistake.
        raise WeightError(f"weight '{name}': a boolean is not a weighting function")
    elif isinstance(spec, numbers.Real):
        num, den = np.array([float(spec)]), np.array([1.0])
        text = _fmt(float(spec))
    elif isinstance(spec, Mapping):
        keys = set(spec)
        if keys != {"num", "den"}:
            raise WeightError(
                f"weight '{name}': a mapping spec needs exactly the keys 'num' and 'den', "
                f"got {sorted(map(str, keys))}"
            )
        num = _coefficients(name, "numerator", spec["num"], allow_scalar=True)
        den = _coefficients(name, "denominator", spec["den"], allow_scalar=True)
        text = _coefficient_text(num, den)
    elif isinstance(spec, tuple | list) and len(spec) == 2:
        num = _coefficients(name, "numerator", spec[0], allow_scalar=False)
        den = _coefficients(name, "denominator", spec[1], allow_scalar=False)
        text = _coefficient_text(num, den)
    else:
        raise WeightError(
            f"weight '{name}': unsupported specification {spec!r} (expected an expression "
            "string, a real number, {'num': [...], 'den': [...]} or (num, den))"
        )
    num, den = _validated_coefficients(name, num, den)
    return Weight(name=name, text=text, numerator=tuple(num), denominator=tuple(den))


# ----------------------------------------------------------------------------
# Validation shared by all specification forms
# ----------------------------------------------------------------------------


def _validated_coefficients(
    name: str, num: np.ndarray, den: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Check a polynomial ratio and return it with a monic denominator."""
    for label, poly in (("numerator", num), ("denominator", den)):
        bad = poly[~np.isfinite(poly)]
        if bad.size:
            raise WeightError(f"weight '{name}': {label} coefficient {bad[0]} is not finite")
    num, den = _trim(num), _trim(den)
    if not np.any(den):
        raise WeightError(f"weight '{name}': denominator is identically zero")
    if not np.any(num):
        raise WeightError(f"weight '{name}': weight is identically zero")
    if len(num) > len(den):
        raise WeightError(
            f"weight '{name}': not proper (numerator degree {len(num) - 1} > "
            f"denominator degree {len(den) - 1})"
        )
    if len(den) - 1 > MAX_ORDER:
        raise WeightError(
            f"weight '{name}': order {len(den) - 1} exceeds the maximum of {MAX_ORDER}"
        )
    with np.errstate(over="ignore", invalid="ignore"):  # the error raised next, not a warning
        num, den = num / den[0], den / den[0]
    if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
        raise WeightError(f"weight '{name}': coefficients overflow when the denominator is scaled")
    _check_stable(name, den)
    return num, den


def _check_stable(name: str, den: np.ndarray) -> None:
    """Raise unless every root of the monic polynomial `den` is strictly in the left half-plane."""
    if len(den) == 1:
        return
    poles = np.roots(den)
    # Relative to each pole (damping ratio), plus a floor relative to the largest pole:
    # the root finder only resolves small poles to about eps times the largest one.
    margin = POLE_RTOL * np.abs(poles) + _SCALE_RTOL * np.abs(poles).max()
    unstable = poles[poles.real > margin]
    if unstable.size:
        raise WeightError(
            f"weight '{name}': unstable, {_fmt_poles(unstable)} in the right half-plane; "
            "weights must be stable for H-infinity synthesis"
        )
    on_axis = poles[poles.real >= -margin]
    if not on_axis.size and np.any(den <= 0):
        # All coefficients of a stable polynomial are positive; if the root finder moved a
        # repeated imaginary-axis pole slightly left, report the right-most poles instead.
        on_axis = poles[poles.real >= poles.real.max() - margin.max()]
    if on_axis.size:
        raise WeightError(
            f"weight '{name}': {_fmt_poles(on_axis, on_axis=True)} on (or numerically "
            f"indistinguishable from) the imaginary axis (damping ratio below {POLE_RTOL:g}); "
            "H-infinity synthesis cannot handle weights "
            "with imaginary-axis poles - move them slightly into the left half-plane, e.g. "
            "s + 1e-3*w instead of s, or s^2 + 2e-3*w*s + w^2 instead of s^2 + w^2"
        )


def _fmt_poles(poles: np.ndarray, on_axis: bool = False) -> str:
    """Describe poles for a message, listing each conjugate pair once."""
    shown = []
    for p in poles[poles.imag >= 0]:
        re_part = "" if on_axis else _fmt(p.real)
        if p.imag == 0:
            shown.append("0" if on_axis else re_part)
        elif on_axis:
            shown.append(f"±{_fmt(p.imag)}j")
        else:
            shown.append(f"{re_part}±{_fmt(p.imag)}j")
    shown = list(dict.fromkeys(shown))  # repeated poles once
    noun = "pole at s = " if len(shown) == 1 and "±" not in shown[0] else "poles at s = "
    verb = " is" if noun.startswith("pole ") else " are"
    return noun + ", ".join(shown) + verb


def _fmt(x: float) -> str:
    return format(x, ".6g")


def _trim(poly: np.ndarray) -> np.ndarray:
    """Drop exactly-zero leading coefficients (keep one zero for the zero polynomial)."""
    nonzero = np.flatnonzero(poly)
    return poly[nonzero[0] :] if nonzero.size else poly[-1:] * 0.0


def _coefficients(name: str, label: str, value, allow_scalar: bool) -> np.ndarray:
    """Convert a user coefficient list to a float array, refusing strings, bools and complex."""
    if allow_scalar and isinstance(value, numbers.Real) and not isinstance(value, bool):
        return np.array([float(value)])
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise WeightError(
            f"weight '{name}': {label} must be a list of real coefficients, got {value!r}"
        )
    coeffs = []
    for c in value:
        if isinstance(c, bool) or not isinstance(c, numbers.Real):
            raise WeightError(f"weight '{name}': {label} coefficient {c!r} is not a real number")
        coeffs.append(float(c))
    if not coeffs:
        raise WeightError(f"weight '{name}': {label} coefficient list is empty")
    return np.array(coeffs)


def _coefficient_text(num: np.ndarray, den: np.ndarray) -> str:
    return "num=[" + ", ".join(map(_fmt, num)) + "], den=[" + ", ".join(map(_fmt, den)) + "]"


def _checked_constants(name: str, constants: Mapping[str, float] | None) -> dict[str, object]:
    """Return the name table for expressions: ``pi`` plus the caller's constants."""
    names: dict[str, object] = {"pi": math.pi}
    if constants is None:
        return names
    if not isinstance(constants, Mapping):
        raise WeightError(f"weight '{name}': constants must be a mapping of names to numbers")
    for key, value in constants.items():
        if not isinstance(key, str) or not _NAME_RE.fullmatch(key):
            raise WeightError(f"weight '{name}': constant name {key!r} is not an identifier")
        if key == "s" or (key == "pi" and value != math.pi):
            raise WeightError(f"weight '{name}': constant name '{key}' is reserved")
        # Values are checked when used, so one bad constant does not break unrelated weights.
        names[key] = value
    return names


# ----------------------------------------------------------------------------
# Tokenizer and recursive-descent parser
# ----------------------------------------------------------------------------

_Rational = tuple[np.ndarray, np.ndarray]


@dataclass(frozen=True)
class _Token:
    kind: str  # 'num', 'name', 'op' or 'end'
    text: str
    pos: int  # 1-based column of the first character

    def describe(self) -> str:
        return "end of input" if self.kind == "end" else f"'{self.text}' at position {self.pos}"


class _Parser:
    """Evaluate an expression in ``s`` to a ratio of polynomial coefficient arrays."""

    def __init__(self, name: str, text: str, names: dict[str, object]):
        self.name = name
        self.names = names
        self.tokens = self._tokenize(text)
        self.i = 0
        self.depth = 0

    def error(self, message: str) -> WeightError:
        return WeightError(f"weight '{self.name}': {message}")

    # -- tokenizer -----------------------------------------------------------

    def _tokenize(self, text: str) -> list[_Token]:
        if len(text) > _MAX_TEXT_LENGTH:
            raise self.error(f"expression longer than {_MAX_TEXT_LENGTH} characters")
        tokens = []
        i = 0
        while i < len(text):
            ch = text[i]
            if ch in _WHITESPACE:
                i += 1
                continue
            m = _NUMBER_RE.match(text, i)
            if m:
                end = m.end()
                if end < len(text) and text[end] in _WORD_CHARS:
                    # e.g. '2s', '1e', '1.2.3': no implicit multiplication, no sloppy numbers.
                    j = end
                    while j < len(text) and text[j] in _WORD_CHARS:
                        j += 1
                    raise self.error(
                        f"malformed number '{text[i:j]}' at position {i + 1} (use '*' to multiply)"
                    )
                tokens.append(_Token("num", m.group(), i + 1))
                i = end
                continue
            m = _NAME_RE.match(text, i)
            if m:
                tokens.append(_Token("name", m.group(), i + 1))
                i = m.end()
                continue
            op = next((op for op in _OPERATORS if text.startswith(op, i)), None)
            if op is None:
                raise self.error(f"unexpected character {ch!r} at position {i + 1}")
            tokens.append(_Token("op", "^" if op == "**" else op, i + 1))
            i += len(op)
        if not tokens:
            raise self.error("empty expression")
        tokens.append(_Token("end", "", len(text) + 1))
        return tokens

    # -- helpers -------------------------------------------------------------

    @property
    def tok(self) -> _Token:
        return self.tokens[self.i]

    def accept(self, *ops: str) -> _Token | None:
        tok = self.tok
        if tok.kind == "op" and tok.text in ops:
            self.i += 1
            return tok
        return None

    def enter(self) -> None:
        self.depth += 1
        if self.depth > _MAX_DEPTH:
            raise self.error(f"expression nested more than {_MAX_DEPTH} levels deep")

    # -- grammar -------------------------------------------------------------

    def parse(self) -> _Rational:
        value = self.expr()
        tok = self.tok
        if tok.kind != "end":
            if tok.text == ")":
                raise self.error(
                    f"unbalanced parentheses: ')' at position {tok.pos} has no matching '('"
                )
            raise self.error(
                f"unexpected {tok.describe()} after a complete expression (missing operator?)"
            )
        return value

    def expr(self) -> _Rational:
        value = self.term()
        while op := self.accept("+", "-"):
            value = _add(value, self.term(), -1.0 if op.text == "-" else 1.0)
        return value

    def term(self) -> _Rational:
        value = self.unary()
        while op := self.accept("*", "/"):
            rhs = self.unary()
            if op.text == "*":
                value = _mul(value, rhs)
            else:
                if not np.any(rhs[0]):
                    raise self.error(f"division by a zero polynomial at position {op.pos}")
                value = _mul(value, (rhs[1], rhs[0]))
        return value

    def unary(self) -> _Rational:
        if op := self.accept("+", "-"):
            self.enter()
            num, den = self.unary()
            self.depth -= 1
            return (-num if op.text == "-" else num), den
        return self.power()

    def power(self) -> _Rational:
        base = self.atom()
        if op := self.accept("^"):
            exponent = self.exponent(op)
            order = max(len(base[0]), len(base[1])) - 1
            if order * exponent > MAX_ORDER:
                raise self.error(
                    f"power at position {op.pos} gives order {order * exponent}, "
                    f"more than the maximum of {MAX_ORDER}"
                )
            base = _pow(base, exponent)
        return base

    def exponent(self, op: _Token) -> int:
        tok = self.tok
        if tok.kind != "num":
            raise self.error(
                f"exponent after '^' at position {op.pos} must be a non-negative integer "
                f"literal, found {tok.describe()}"
            )
        self.i += 1
        value = float(tok.text)
        if not value.is_integer():
            raise self.error(
                f"exponent {tok.text} at position {tok.pos} is not a non-negative integer"
            )
        if value > MAX_ORDER:
            raise self.error(
                f"exponent {tok.text} at position {tok.pos} exceeds the maximum of {MAX_ORDER}"
            )
        result = int(value)
        if nxt := self.accept("^"):  # right-associative: 2^3^2 == 2^9
            self.enter()
            result **= self.exponent(nxt)
            self.depth -= 1
            if result > MAX_ORDER:
                raise self.error(
                    f"exponent at position {tok.pos} evaluates to {result}, "
                    f"more than the maximum of {MAX_ORDER}"
                )
        return result

    def atom(self) -> _Rational:
        tok = self.tok
        if tok.kind == "num":
            self.i += 1
            value = float(tok.text)
            if not math.isfinite(value):
                raise self.error(f"number {tok.describe()} is not finite")
            return np.array([value]), np.array([1.0])
        if tok.kind == "name":
            self.i += 1
            if tok.text == "s":
                return np.array([1.0, 0.0]), np.array([1.0])
            return np.array([self.constant(tok)]), np.array([1.0])
        if self.accept("("):
            self.enter()
            value = self.expr()
            self.depth -= 1
            if not self.accept(")"):
                if self.tok.kind == "end":
                    raise self.error(
                        f"unbalanced parentheses: '(' at position {tok.pos} is never closed"
                    )
                raise self.error(
                    f"expected ')' to close '(' at position {tok.pos}, found {self.tok.describe()}"
                )
            return value
        if tok.kind == "end":
            raise self.error("expression ends where a number, 's', a name or '(' was expected")
        raise self.error(f"expected a number, 's', a name or '(' but found {tok.describe()}")

    def constant(self, tok: _Token) -> float:
        if tok.text not in self.names:
            known = ", ".join(["s", *sorted(self.names)])
            raise self.error(
                f"unknown identifier '{tok.text}' at position {tok.pos} (known names: {known})"
            )
        value = self.names[tok.text]
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise self.error(f"constant '{tok.text}' = {value!r} is not a real number")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(f"constant '{tok.text}' = {value} is not finite")
        return value


# ----------------------------------------------------------------------------
# Rational-function arithmetic on coefficient arrays (highest power first)
# ----------------------------------------------------------------------------


def _normalized(num: np.ndarray, den: np.ndarray) -> _Rational:
    """Trim exact leading zeros and scale so the denominator is monic.

    Keeping denominators monic means polynomials stay polynomials (den == [1]) and
    equal denominators are recognised in :func:`_add`.
    """
    num, den = _trim(num), _trim(den)
    # A coefficient that overflows becomes inf or nan: _validated_coefficients names it.
    with np.errstate(over="ignore", invalid="ignore"):
        return num / den[0], den / den[0]


def _add(a: _Rational, b: _Rational, sign: float) -> _Rational:
    if a[1].shape == b[1].shape and np.array_equal(a[1], b[1]):
        # Exactly the same denominator: adding numerators avoids a spurious common factor.
        return _normalized(np.polyadd(a[0], sign * b[0]), a[1])
    num = np.polyadd(np.polymul(a[0], b[1]), sign * np.polymul(b[0], a[1]))
    return _normalized(num, np.polymul(a[1], b[1]))


def _mul(a: _Rational, b: _Rational) -> _Rational:
    return _normalized(np.polymul(a[0], b[0]), np.polymul(a[1], b[1]))


def _pow(a: _Rational, exponent: int) -> _Rational:
    num, den = np.array([1.0]), np.array([1.0])
    for _ in range(exponent):
        num, den = np.polymul(num, a[0]), np.polymul(den, a[1])
    return _normalized(num, den)
