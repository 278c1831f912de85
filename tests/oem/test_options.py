"""The options object that estimate, estimate_batch, the command line and the seam share."""

import ast
import dataclasses
import datetime
import inspect

import numpy as np
import pytest

import ped_jax as pj
import ped_jax._seam as seam
from ped_jax._cli._config import ConfigError
from ped_jax._cli._estimation import estimation_options
import helpers as H

Options = seam.OutputErrorOptions


def _keywords(fn, leave_out=("model", "maneuvers")) -> dict:
    return {n: p.default for n, p in inspect.signature(fn).parameters.items() if n not in leave_out}


def test_the_fields_are_estimates_keywords_with_its_defaults():
    fields = {f.name: f.default for f in dataclasses.fields(Options)}
    assert fields == _keywords(pj.estimate)
    batch = _keywords(pj.estimate_batch, ("model", "maneuvers", "batch_size", "on_result"))
    assert batch == {k: v for k, v in fields.items() if k != "R_per_maneuver"}
    assert Options.names() == tuple(fields)


def test_the_shared_fields_keep_estimate_fems_names():
    """The fields of the base class that the filter error method also takes are named as its keywords."""
    base = {f.name for f in dataclasses.fields(Options.__mro__[1])}
    fem = set(_keywords(pj.estimate_fem))
    assert {"start", "fixed", "method", "max_iterations", "rtol", "integrator"} <= base & fem
    assert base <= set(Options.names())


def test_built_by_keyword_only_and_immutable():
    with pytest.raises(TypeError):
        Options({"Ma": -7.0})
    o = Options(method="lm")
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.method = "gn"


def test_every_field_has_a_type_and_a_one_line_docstring():
    for cls in Options.__mro__[:2]:
        body = ast.parse(inspect.getsource(cls)).body[0].body
        for k, node in enumerate(body):
            if isinstance(node, ast.AnnAssign):
                doc = body[k + 1] if k + 1 < len(body) else None
                assert isinstance(doc, ast.Expr) and isinstance(doc.value, ast.Constant), node.target.id
                assert "\n" not in doc.value.value.strip() and doc.value.value.strip(), node.target.id


def test_checked_resolves_and_normalises():
    o = Options(start={"Ma": np.float32(-7.0)}, fixed="Zde", method="lm").checked()
    assert o.start == {"Ma": -7.0} and type(o.start["Ma"]) is float
    assert o.fixed == ("Zde",) and o.method == "levenberg-marquardt"
    assert o.checked() == o
    assert Options(fixed=["Za", "Ma"]).checked().fixed == ("Za", "Ma")


@pytest.mark.parametrize("kw, message", [
    (dict(start=[1.0]), "start: expected a mapping name -> value, got list"),
    (dict(start={"Ma": float("nan")}), "start['Ma']: expected a finite number, got nan"),
    (dict(method="newton"), "method: 'newton' is not one of ['gauss-newton', 'levenberg-marquardt'] (or ['gn', 'lm'])"),
    (dict(covariance="round"), "covariance: 'round' is not one of ['diagonal', 'full']"),
    (dict(max_iterations=True), "max_iterations: must be an integer >= 1, got True"),
    (dict(rtol=2.0), "rtol: must be a number in (0, 1), got 2.0"),
    (dict(integrator="rk45"), "integrator: 'rk45' is not one of ['euler', 'rk2', 'rk4']"),
    (dict(jacobian="sparse"), "jacobian: 'sparse' is not one of ['dense', 'structured']"),
    # the first of several errors, in the order estimate has always checked them
    (dict(rtol=0.0, covariance="round", method="newton"), "method: 'newton'"),
    (dict(jacobian="sparse", max_iterations=0), "max_iterations: must be"),
])
def test_checked_names_the_field_as_estimate_does(kw, message):
    with pytest.raises((TypeError, ValueError)) as checked:
        Options(**kw).checked()
    assert str(checked.value).startswith(message)
    with pytest.raises(type(checked.value)) as estimated:
        pj.estimate(H.stable_model(), H.stable_maneuver(n=50), **kw)
    assert str(estimated.value) == str(checked.value)


def test_the_seam_takes_the_options_names_only():
    with pytest.raises(TypeError, match=r"unknown arguments \['tolerance'\]"):
        seam.prepare_problem(H.stable_model(), H.stable_maneuver(n=50), tolerance=1e-3)


@pytest.mark.parametrize("estimator, fn", [("output-error", pj.estimate), ("filter-error", pj.estimate_fem)])
def test_the_command_line_takes_and_type_checks_every_option(estimator, fn):
    """Each keyword of the estimator but start and fixed (from [parameters]) is a key of [estimation],
    its TOML type checked: a new option needs its line in the command line's table of types."""
    names = [n for n in _keywords(fn) if n not in ("start", "fixed")]
    assert names
    for name in names:
        with pytest.raises(ConfigError) as err:
            estimation_options({"estimation": {"estimator": estimator, name: datetime.date(2024, 1, 1)}})
        assert str(err.value).startswith(f"estimation.{name}: expected"), str(err.value)
    with pytest.raises(ConfigError, match="estimation.start: unknown key"):
        estimation_options({"estimation": {"start": {}}})
