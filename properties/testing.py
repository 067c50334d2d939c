"""The theorems as pytest tests for your own implementation, for your own CI.

In a test file of your project (with trail installed)::

    from properties.testing import theorem_tests

    test_my_traversal = theorem_tests("mypackage.bvh:MyTraversal", examples=50)

``pytest`` then runs one test per theorem (``test_my_traversal[closest_hit_bit_identical]``,
...), each on the regression corpus's cases of that theorem (``fuzz/corpus``, as ``trail
check``) and over ``examples`` generated cases (default: the Hypothesis profile's, 200 under
``CI=true``), with the real-mesh Embree theorem and the hard cases (hard placements, closed
meshes, the tessellated square: the ones stated for what the implementation's intersector
declares, the others skipped with the reason) included unless ``meshes=False`` / ``hard=False``. A failure shows Hypothesis's shrunk case (tree, rays, k,
both answers, pasteable into a test); with ``repro_dir`` it is also written as a repro file
that names your implementation, for ``trail replay`` and the minimizer.
"""

from __future__ import annotations

from typing import Optional, Sequence

__all__ = ["theorem_tests"]


def theorem_tests(impl, *, examples: Optional[int] = None, theorems: Optional[Sequence[str]] = None,
                  meshes: bool = True, hard: bool = True, repro_dir=None, max_nodes: int = 12):
    """A pytest test function, parametrized over the theorems, that checks ``impl`` (a
    :class:`properties.Traversal` or its ``MODULE:NAME``, loaded when the test runs).

    ``theorems``: names to run (default: every tree theorem, plus ``agrees_with_embree`` and
    ``hard_cases_bit_identical`` as ``meshes`` and ``hard`` say); ``examples`` per theorem;
    ``max_nodes`` bounds generated trees (small trees find most faults fastest)."""
    import pytest

    from . import theorems as T

    if examples is not None and int(examples) < 1:
        raise ValueError(f"examples={examples}: a theorem needs at least 1 example")
    names = list(theorems) if theorems is not None else (
        list(T.THEOREMS) + (list(T.MESH_THEOREMS) if meshes else [])
        + (list(T.HARD_THEOREMS) + list(T.CLOSED_MESH_THEOREMS) + list(T.SQUARE_THEOREMS) if hard else []))
    every = {**T.THEOREMS, **T.MESH_THEOREMS, **T.HARD_THEOREMS, **T.CLOSED_MESH_THEOREMS,
             **T.SQUARE_THEOREMS}
    unknown = [n for n in names if n not in every]
    if unknown:
        raise ValueError(f"theorems={unknown!r}: not among {sorted(every)}")

    @pytest.mark.parametrize("theorem", names)
    def test(theorem):
        _check(impl, theorem, examples=examples, repro_dir=repro_dir, max_nodes=max_nodes)

    return test


def _check(impl, name: str, *, examples, repro_dir, max_nodes):
    from hypothesis import HealthCheck, example, given, settings

    from . import protocol, runner
    from . import strategies as S
    from . import theorems as T

    obj = protocol.load(impl) if isinstance(impl, str) else protocol.validate(impl)
    if name in T.THEOREMS:
        strategy, fn = S.cases(max_nodes=max_nodes, max_depth=max_nodes), T.THEOREMS[name]
    elif name in T.MESH_THEOREMS:
        strategy, fn = S.mesh_cases(max_rays=8), T.MESH_THEOREMS[name]
    elif name in T.CLOSED_MESH_THEOREMS:
        from . import hard_case_strategies as H

        strategy, fn = H.closed_mesh_cases(max_rays=16), T.CLOSED_MESH_THEOREMS[name]
    elif name in T.SQUARE_THEOREMS:
        from . import hard_case_strategies as H

        strategy, fn = H.square_cases(max_rays=16), T.SQUARE_THEOREMS[name]
    else:
        from . import hard_case_strategies as H

        strategy, fn = H.hard_traversal_cases(max_rays=16), T.HARD_THEOREMS[name]
    if not runner.takes_impl(fn):
        import pytest

        pytest.skip(f"{name} is not stated for other implementations (no impl argument)")
    missing = runner.not_declared(fn, obj)
    if missing:
        import pytest

        pytest.skip(f"{name} is stated for implementations that declare "
                    f"{' and '.join(p + '=True' for p in missing)}")
    failing = {}

    def body(case):
        try:
            fn(case, impl=obj)
        except AssertionError:
            failing["case"] = case
            raise

    kw = {} if examples is None else {"max_examples": examples}
    test = given(strategy)(body)
    for case in runner.corpus_cases(name):  # the regression corpus first, as trail check does
        test = example(case)(test)
    test = settings(deadline=None, suppress_health_check=list(HealthCheck), **kw)(test)
    try:
        test()
    except AssertionError as e:
        if repro_dir is not None and "case" in failing:
            path = runner._save_repro(failing["case"], name, str(e), repro_dir, impl=obj)
            if path:
                raise AssertionError(f"{e}\n(repro written to {path})") from e
        raise
