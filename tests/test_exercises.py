"""helpers.exercises.check: the verdicts chapters print for the reader's answers."""

import numpy as np

from helpers.exercises import check


def test_check_verdicts(capsys):
    assert check("E", None, 1.0) is None
    assert check("E", 1.0000001, 1.0) is True
    assert check("E", 2.0, 1.0, hint="look again") is False
    assert check("E", [1.0, 2.0], 1.0) is False
    assert check("E", "abc", 1.0) is False
    assert check("E", -3 * np.eye(3), np.eye(3), up_to_scale=True) is True
    assert check("E", np.diag([1.0, 2, 3]), np.eye(3), up_to_scale=True) is False
    assert check("E", 5, test=lambda a: a > 3 or "too small") is True
    assert check("E", 1, test=lambda a: a > 3 or "too small") is False
    assert check("E", 1, test=lambda a: 1 / 0) is False  # an exception in the test is a verdict
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "E: not attempted (set `answer`, then run this cell again)"
    assert out[1] == "E: correct"
    assert out[2] == "E: not right yet (hint: look again)"
    assert "expected shape ()" in out[3] and "too small" in out[8] and "ZeroDivisionError" in out[9]
    assert "1.0" not in out[2]  # the expected value is not given away
