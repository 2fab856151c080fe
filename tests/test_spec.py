"""The trusted comparisons of autograder.spec, on their own: a student's decoded values
against the reference's, where one wrong element, a [B, 1] for a [B], a NaN, booleans or
a lying type must each fail, and feedback must never quote what the student's code made."""

from __future__ import annotations

import base64

import numpy as np
import pytest

from autograder.spec import (
    Mismatch,
    Output,
    Rejected,
    as_array,
    as_int,
    as_number,
    decode,
    decode_output,
    describe,
    encode,
    expect_close,
    pair,
    shown_error,
    shown_shape,
    single,
    unchanged,
)


def encoded(array: np.ndarray) -> dict:
    return {"__nd__": "<f8", "shape": list(array.shape),
            "b64": base64.b64encode(np.ascontiguousarray(array, dtype="<f8").tobytes()).decode()}


def test_expect_close_fails_on_one_wrong_element_among_many() -> None:
    want = np.linspace(-3.0, 3.0, 1000)
    got = want.copy()
    expect_close(got, want, "x")
    got[517] += 1e-3
    with pytest.raises(Mismatch, match="wrong values"):
        expect_close(got, want, "x")
    # an allclose replaced by isclose(...).any() would let this pass: one element right
    mostly_wrong = want + 1.0
    mostly_wrong[0] = want[0]
    with pytest.raises(Mismatch):
        expect_close(mostly_wrong, want, "x")


def test_tolerances_are_the_ones_asked_for() -> None:
    want = np.array([1.0, 100.0])
    expect_close(want + np.array([5e-9, 5e-7]), want, "x", atol=1e-8, rtol=1e-8)
    with pytest.raises(Mismatch):
        expect_close(want + np.array([0.0, 1e-5]), want, "x", atol=1e-8, rtol=1e-8)
    expect_close(want + 1e-3, want, "x", atol=1e-2, rtol=0.0)


def test_shapes_must_match_exactly() -> None:
    with pytest.raises(Mismatch, match=r"shape \(4, 1\), expected shape \(4,\)"):
        as_array(np.zeros((4, 1)), (4,), "target")
    with pytest.raises(Mismatch, match=r"expected shape \(4, 1\)"):
        as_array(np.zeros(4), (4, 1), "target")
    with pytest.raises(Mismatch):  # broadcasting would make these "close"
        expect_close(np.zeros((4, 1)), np.zeros(4), "target")
    assert as_array([[1, 2], [3, 4]], (2, 2), "m").dtype == np.float64


def test_nan_infinity_booleans_and_lying_types_are_refused() -> None:
    with pytest.raises(Mismatch, match="NaN"):
        as_array(np.array([1.0, np.nan]), (2,), "x")
    with pytest.raises(Mismatch, match="NaN"):
        as_array(np.array([np.inf, 0.0]), (2,), "x")
    with pytest.raises(Mismatch, match="booleans"):
        as_array(np.array([True, False]), (2,), "x")
    with pytest.raises(Mismatch):
        as_array(Rejected("an object of another type"), (2,), "x")
    with pytest.raises(Mismatch):
        as_array([1.0, "2"], (2,), "x")
    with pytest.raises(Mismatch, match="one number"):
        as_number(True, "x")
    with pytest.raises(Mismatch):
        as_number(float("nan"), "x")
    assert as_number(np.array(2.5), "x") == 2.5
    with pytest.raises(Mismatch, match="expected integers"):
        as_array(np.array([0.0, 1.5]), (2,), "pi", integer=True)
    with pytest.raises(Mismatch):
        as_int(1.0, "n")


def test_decode_yields_only_plain_values() -> None:
    array = np.arange(6.0).reshape(2, 3)
    assert np.array_equal(decode(encoded(array)), array)
    bad_shape = dict(encoded(array), shape=[4, 3])
    assert isinstance(decode(bad_shape), Rejected)
    assert isinstance(decode({"__nd__": "|O", "shape": [1], "b64": ""}), Rejected)
    assert isinstance(decode({"__eq__": True}), Rejected)
    assert isinstance(decode([[[[[[[[[[[[1]]]]]]]]]]]]), list)  # nesting is capped, not recursed on
    assert decode([1, 2.5, None, "x"]) == [1, 2.5, None, "x"]
    assert decode({"__float__": "inf"}) == float("inf")


def test_single_pair_and_unchanged() -> None:
    with pytest.raises(Mismatch, match="raised ValueError"):
        single(Output([], [], "ValueError"))
    with pytest.raises(Mismatch, match="no value"):
        single(Output([1, 2], [], None))
    with pytest.raises(Mismatch, match=r"return \(V, pi\)"):
        pair(Output([[1.0]], [], None), "solver")
    P = np.eye(3)
    unchanged(Output([0], [P.copy()], None), [P], "f")
    modified = P.copy()
    modified[0, 0] = 2.0
    with pytest.raises(Mismatch, match="modified"):
        unchanged(Output([0], [modified], None), [P], "f")


def test_feedback_never_quotes_the_students_own_text() -> None:
    """Type names, rejected values and shapes are the student's to choose: a class named
    after the hidden inputs, or an array whose shape spells them, must not be quoted."""
    assert shown_error("ValueError") == "ValueError"
    assert shown_error("ReferenceWithheld") == "ReferenceWithheld"
    assert "LEAK" not in shown_error("LEAK gamma=0.9 V=[1.5, 2.5]")
    out = decode_output({"returns": [], "after": [], "error": "LEAK gamma=0.9"})
    assert out.error == "an exception of a class defined in the notebook"
    assert decode_output({"garbage": True}).error == "a result the grader could not read"
    assert "LEAK" not in repr(decode({"__reject__": "LEAK gamma=0.9"}))
    assert shown_shape((7, 1), (7,)) == "shape (7, 1)" and shown_shape((3, 7), (7, 3)) == "shape (3, 7)"
    assert shown_shape((900,), (7,)) == "another shape"
    with pytest.raises(Mismatch) as info:
        as_array(np.zeros(914), (7,), "backup")
    assert "914" not in str(info.value)
    assert "914" not in describe(np.zeros(914)) and "914" not in describe(list(range(914)))


# --------------------------------------------------------------------------- tensors


def test_tensors_cross_the_sandbox_as_plain_data(monkeypatch: pytest.MonkeyPatch) -> None:
    """A hidden input declared as a Tensor arrives as a real torch tensor of its dtype and
    requires_grad; a tensor returned comes back as a TensorValue with both, read through the
    parts of torch taken before student code ran (a patched torch.Tensor.numpy changes nothing)."""
    import torch

    from autograder.harness import Encoder, TorchParts, decode_input
    from autograder.spec import Tensor, TensorValue, TorchRng

    parts = TorchParts()
    x, seed = decode_input([encode(Tensor(np.array([1.0, -2.0]), requires_grad=True)), encode(TorchRng(7))], np,
                           parts)
    assert type(x) is torch.Tensor and x.dtype == torch.float32 and x.requires_grad
    assert torch.equal(torch.rand(3, generator=seed), torch.rand(3, generator=torch.Generator().manual_seed(7)))
    monkeypatch.setattr(torch.Tensor, "numpy", lambda self, *a, **k: np.zeros(2, dtype=np.float32))
    got = decode(Encoder(parts)(x * 3.0))
    assert isinstance(got, TensorValue) and got.dtype == "float32" and got.requires_grad
    assert got.array.tolist() == [3.0, -6.0]
    assert decode(Encoder(parts)(torch.tensor([True, False]))).dtype == "bool"
    assert Encoder(parts)(torch.nn.Parameter(torch.ones(2))) == {"__reject__": "object"}  # a subclass
    assert Encoder()(torch.ones(2)) == {"__reject__": "object"}  # a lesson without tensors sends none


def test_gradients_of_a_result_name_the_inputs_they_reach() -> None:
    import torch

    from autograder.harness import TorchParts

    parts = TorchParts()
    a, b = torch.tensor([1.0, 2.0], requires_grad=True), torch.tensor([3.0, 4.0], requires_grad=True)
    grad_a, grad_b = parts.input_grads(a * b.detach(), [a, b])
    assert grad_a.tolist() == [3.0, 4.0] and grad_b is None  # the detached input gets none
    assert parts.input_grads(np.ones(2), [a]) == [None]


def test_malformed_tensors_are_refused_and_tensors_are_not_arrays() -> None:
    from autograder.spec import TensorValue, as_tensor

    good = {"__tensor__": "float32", "shape": [2], "b64": encoded(np.array([1.0, 2.0]))["b64"], "data": "<f8",
            "requires_grad": False}
    assert isinstance(decode(good), TensorValue)
    assert isinstance(decode({**good, "__tensor__": "complex64"}), Rejected)
    assert isinstance(decode({**good, "requires_grad": "yes"}), Rejected)
    assert isinstance(decode({**good, "shape": [3]}), Rejected)
    value = decode(good)
    assert as_tensor(value, (2,), "x").tolist() == [1.0, 2.0]
    with pytest.raises(Mismatch, match="expected a torch tensor"):
        as_tensor(np.array([1.0, 2.0]), (2,), "x")
    assert as_tensor(np.array([1.0, 2.0]), (2,), "x", or_array=True).tolist() == [1.0, 2.0]
    with pytest.raises(Mismatch, match="expected float64"):
        as_tensor(value, (2,), "x", dtypes=("float64",))
    with pytest.raises(Mismatch, match="expected an array"):
        as_array(value, (2,), "x")


def test_in_process_cases_send_gradients_back() -> None:
    """A case that asks for gradients (Case.grads) gets them in Output.grads: what a check needs
    to tell a loss that detaches an input from one that does not."""
    from autograder.hidden import run_cases
    from autograder.spec import Case, GradedQuestion, Tensor

    seen = []

    def check(case, out):
        seen.append(out.grads)

    question = GradedQuestion("test_loss", "loss", lambda rng: [])
    cases = [Case("a batch", (Tensor(np.array([1.0, 2.0]), requires_grad=True),
                              Tensor(np.array([0.5, 0.5]), requires_grad=True)), check, grads=(0, 1))]
    run_cases(question, {"loss": lambda x, w: (x * w.detach()).sum()}, cases)
    assert seen[0][0].array.tolist() == [0.5, 0.5] and seen[0][1] is None


def test_networks_dicts_result_objects_and_statistics_cross_as_plain_data() -> None:
    """What the lessons' functions take and return besides tensors: a network (its parameters
    go in, and come back after the call when reported), a dict of arrays, a result object (only
    the attributes asked for come back), a tuple whose parts have gradients of their own, and a
    statistic passed by name."""
    import torch

    from autograder.hidden import run_cases
    from autograder.spec import Case, GradedQuestion, Module, ModuleValue, Statistic, Tensor, TensorValue

    seen: list[Output] = []

    def keep(case, out):
        seen.append(out)

    def halve_in_place(net, other):
        with torch.no_grad():
            for p in net.parameters():
                p.mul_(0.5)
        return {"count": np.int64(sum(1 for _ in net.parameters())), "first": np.ones(2)}

    class Result:
        statistic, pvalue = np.float64(1.5), 0.25

    def pair_of(x):
        return x * 2.0, (x**2).sum()

    weights = (Tensor(np.array([2.0, 4.0])), Tensor(np.array([[1.0]]), requires_grad=True))
    namespace = {"update": halve_in_place, "test": lambda: Result(), "pair": pair_of,
                 "apply": lambda sample, statistic: statistic(sample)}
    run_cases(GradedQuestion("u", "update", lambda rng: []), namespace,
              [Case("nets", (Module(weights), Module(weights[:1])), keep, report=(0, 1))])
    run_cases(GradedQuestion("t", "test", lambda rng: []), namespace,
              [Case("object", (), keep, attributes=("statistic", "pvalue"))])
    run_cases(GradedQuestion("p", "pair", lambda rng: []), namespace,
              [Case("tuple", (Tensor(np.array([1.0, 3.0]), requires_grad=True),), keep, grads=(0,), grads_of=(0, 1))])
    run_cases(GradedQuestion("s", "apply", lambda rng: []), namespace,
              [Case("by name", (np.array([1.0, 5.0, 3.0]), Statistic("midrange")), keep)])
    nets, obj, parts, stat = seen
    assert nets.returns == [{"count": 2, "first": pytest.approx(np.ones(2))}]
    target, other = nets.after
    assert isinstance(target, ModuleValue) and isinstance(other, ModuleValue)
    assert [p.array.tolist() for p in target.parameters] == [[1.0, 2.0], [[0.5]]]
    assert target.parameters[1].requires_grad and not target.parameters[0].requires_grad
    assert [p.array.tolist() for p in other.parameters] == [[2.0, 4.0]]  # a second module, untouched
    assert target.kept == [True, True] and other.kept == [True]  # updated in place: the same Parameter objects
    assert obj.error is None and obj.attributes == [1.5, 0.25] and isinstance(obj.returns[0], Rejected)
    assert [g.array.tolist() for g in parts.grads] == [[2.0, 2.0], [2.0, 6.0]]  # d Σ2x, d Σx²
    assert isinstance(parts.grads[0], TensorValue)
    assert stat.returns == [3.0] and Statistic("midrange")(np.array([1.0, 5.0, 3.0])) == 3.0
    with pytest.raises(ValueError, match="Statistic must be one of"):
        Statistic("trim_mean")
    assert isinstance(decode({"__dict__": [[1, 2]]}), Rejected)  # keys must be text
    assert isinstance(decode({"__dict__": "no"}), Rejected)
