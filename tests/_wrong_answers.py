"""What every wrong-answer test of the checks asserts (tests/test_checks*.py), and the tally of named mistakes.

A wrong answer comes with the phrase its failure message must contain: the phrase names the mistake it
makes, so a message that names another mistake, or only the generic fallback, fails its test. Where no
specific diagnosis is honest (a number typed in, which no mistake computed from the inputs gives), the
wrong answer is marked :class:`Unnamed` with the reason, and its message must be the fallback itself.
"""

from __future__ import annotations

import re
from collections import Counter

from dpgcore.checks._base import SEE_HINTS


class Unnamed(str):
    """A wrong answer left unnamed on purpose; the string says why no specific diagnosis would be honest."""


# the one reason used so far: an answer that ignores its inputs has no mistake a diagnosis could compute
TYPED_IN = Unnamed("a constant typed in: no mistake computed from the inputs gives it; the check's fresh inputs make it "
                   "fail, and the message shows yours against the expected value")


def assert_names_its_mistake(label: str, message: str, phrase: str, record_property=None) -> None:
    """The check's message starts with the exercise and names the mistake by ``phrase`` (or is the fallback for
    an :class:`Unnamed` one); ``record_property`` (pytest's fixture) notes the outcome for the run's summary."""
    assert message.startswith(f"Exercise {label}"), message
    # the student's line the message quotes is the test's own source, which may hold the phrase: it does not count
    message = re.sub(r" \(in your code: `.*`\)", "", message)
    if isinstance(phrase, Unnamed):
        assert phrase.strip(), "an unnamed wrong answer must say why no diagnosis fits"
        assert SEE_HINTS in message, f"marked unnamed ({phrase}), but the message does not fall back: {message}"
    else:
        assert phrase in message, f"the message does not name '{phrase}': {message}"
        assert SEE_HINTS not in message, f"the phrase '{phrase}' is there, but the diagnosis fell back: {message}"
    if record_property is not None:
        record_property("wrong_answer", f"{label}|{'unnamed' if isinstance(phrase, Unnamed) else 'named'}")


def _order(label: str):
    return tuple(int(part) for part in label.split("."))


def tally(rows) -> tuple[str, int, int]:
    """``rows``: ``(label, named)`` pairs. The per-exercise lines "k of n wrong answers named", the total, k and n."""
    total, named = Counter(), Counter()
    for label, is_named in rows:
        total[label] += 1
        named[label] += bool(is_named)
    lines = [f"  {label:>5}: {named[label]} of {total[label]} wrong answers named" for label in sorted(total, key=_order)]
    k, n = sum(named.values()), sum(total.values())
    lines.append(f"  total: {k} of {n} wrong answers named ({100 * k / max(n, 1):.1f}%) over {len(total)} exercises")
    return "\n".join(lines), k, n
