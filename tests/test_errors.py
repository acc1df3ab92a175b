"""Numerical failures become DesignErrors that say where (issue 10)."""

import numpy as np
import pytest

from ajcli.errors import DesignError, VehicleFileError, design_step


@pytest.mark.parametrize("failure", [
    lambda: np.linalg.solve(np.zeros((2, 2)), np.ones(2)),      # LinAlgError
    lambda: 1 / 0,                                              # ZeroDivisionError
    lambda: float(10 ** 400),                                   # OverflowError
    lambda: np.max(np.array([])),                               # ValueError of a reduction
])
def test_numerical_failures_name_the_step(failure):
    with pytest.raises(DesignError, match=r"^gear 3: numerical failure \(\w+: ") as info:
        with design_step("gear 3"):
            failure()
    assert info.value.__cause__ is not None


def test_a_design_error_gets_the_place_once():
    with pytest.raises(DesignError, match=r"^gear 2: no flat output$"):
        with design_step("gear 2"):
            with design_step("gear 2"):
                raise DesignError("no flat output")


def test_other_ajcli_errors_pass_unchanged():
    err = VehicleFileError("x.toml", [("mass", "missing")])
    with pytest.raises(VehicleFileError) as info:
        with design_step("gear 1"):
            raise err
    assert info.value is err


def test_programming_errors_are_not_hidden():
    with pytest.raises(TypeError):
        with design_step("gear 1"):
            len(5)
