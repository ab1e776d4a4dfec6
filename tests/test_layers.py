"""The heads' maths, initialisation, ranges, gradients and options."""

import math

import numpy as np
import pytest
import torch as th

from sb3_paramact.heads.layers import ClassicTanh, ParamTanh, param_sigmoid, param_tanh
from tests.oracle import PlainClassicTanh, PlainParamTanh


def test_param_tanh_hand_values() -> None:
    x = th.tensor([0.0, 1.0, -2.0, 0.5])
    k = th.tensor([2.0, 0.5, 3.0, 10.0])
    x0 = th.tensor([0.0, 1.0, -1.0, 0.25])
    expected = [0.0, 0.0, math.tanh(3.0 * (-2.0 + 1.0)), math.tanh(10.0 * 0.25)]
    assert param_tanh(x, k, x0).tolist() == pytest.approx(expected, abs=1e-7)
    assert param_sigmoid(x, k, x0).tolist() == pytest.approx(
        [2.0 / (1.0 + math.exp(-k_ * (x_ - x0_))) - 1.0 for x_, k_, x0_ in zip(x.tolist(), k.tolist(), x0.tolist())],
        abs=1e-6,
    )


@pytest.mark.parametrize("weight_norm", [False, True])
@pytest.mark.parametrize("k_init", [1.0, 3.0])
def test_init_is_plain_tanh(weight_norm: bool, k_init: float) -> None:
    head = ParamTanh(3, k_range=(0.1, 25.0), k_init=k_init, weight_norm=weight_norm)
    x = th.randn(64, 3) * 4
    k, x0 = head.activation_parameters(x)
    assert th.allclose(k, th.full_like(k, k_init), atol=1e-5)
    assert th.all(x0 == 0)
    assert th.allclose(head(x), th.tanh(k_init * x), atol=1e-6)


def test_k_stays_in_range_for_extreme_inputs() -> None:
    head = ParamTanh(2, k_range=(0.5, 4.0))
    with th.no_grad():
        head.branches.weight[:2].normal_(0, 10)  # the k branch's weights
    x = th.tensor([[1e6, -1e6], [-1e6, 1e6], [0.0, 0.0]])
    k, _ = head.activation_parameters(x)
    assert th.all(k >= 0.5) and th.all(k <= 4.0)
    out = head(x)
    assert th.isfinite(out).all() and th.all(out.abs() <= 1.0)


@pytest.mark.parametrize("weight_norm", [False, True])
@pytest.mark.parametrize("squash", ["tanh", "sigmoid"])
def test_gradients_reach_both_branches(squash: str, weight_norm: bool) -> None:
    head = ParamTanh(2, squash=squash, weight_norm=weight_norm)  # type: ignore[arg-type]
    x = th.randn(16, 2, requires_grad=True)
    head(x).pow(2).sum().backward()
    for name, param in head.named_parameters():
        assert param.grad is not None, name
        if name != "direction":  # with g = 0 at initialisation, V gets no gradient yet
            # nn.Linear keeps its output units in dim 0; the weight-normalised tensors in their last dim
            k_grad, x0_grad = param.grad.chunk(2, dim=0 if name.startswith("branches.") else -1)
            assert k_grad.abs().sum() > 0, f"k branch of {name}"
            assert x0_grad.abs().sum() > 0, f"x0 branch of {name}"
    assert x.grad is not None and x.grad.abs().sum() > 0


def test_branch_features_size() -> None:
    head = ParamTanh(2, branch_features=5)
    out = head(th.randn(4, 2), th.randn(4, 5))
    assert out.shape == (4, 2)
    weight, bias = head.branch_parameters()
    assert weight.shape == (4, 5) and bias.shape == (4,)


def test_parameter_count_matches_classic() -> None:
    for n in (1, 2, 4, 17):
        param = sum(p.numel() for p in ParamTanh(n).parameters())
        classic = sum(p.numel() for p in ClassicTanh(n).parameters())
        assert param == classic == 2 * (n * n + n)


def test_reset_parameters_restores_init() -> None:
    head = ParamTanh(2, k_init=2.0)
    with th.no_grad():
        for p in head.parameters():
            p.add_(1.0)
    head.reset_parameters()
    x = th.randn(8, 2)
    assert th.allclose(head(x), th.tanh(2.0 * x), atol=1e-6)
    classic = ClassicTanh(2, weight_norm=True)
    with th.no_grad():
        for p in classic.parameters():
            p.add_(1.0)
    classic.reset_parameters()
    weights, biases = classic.layer_parameters()
    # g = ||v||: the effective weights are the (freshly drawn) directions, within nn.Linear's bound 1/sqrt(n).
    assert th.allclose(weights, classic.direction.transpose(1, 2), atol=1e-6)
    bound = 1 / np.sqrt(2)
    assert weights.abs().max() <= bound and biases.abs().max() <= bound


def test_extra_repr_names_options() -> None:
    text = repr(ParamTanh(2, k_range=(0.2, 9.0), squash="sigmoid"))
    assert "k_range=(0.2, 9.0)" in text and "squash='sigmoid'" in text


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        (dict(k_range=(0.0, 25.0)), ValueError, "0 < k_min < k_init < k_max"),
        (dict(k_range=(2.0, 1.0)), ValueError, "0 < k_min < k_init < k_max"),
        (dict(k_range=(0.1, 25.0), k_init=30.0), ValueError, "0 < k_min < k_init < k_max"),
        (dict(k_range=(0.1, 25.0), k_init=0.1), ValueError, "0 < k_min < k_init < k_max"),
        (dict(k_range=(0.1, float("inf"))), ValueError, "finite"),
        (dict(k_range=(0.1, float("nan"))), ValueError, "finite"),
        (dict(k_range=5.0), TypeError, "k_range must be a pair"),
        (dict(k_range=(1.0, 2.0, 3.0)), TypeError, "k_range must be a pair"),
        (dict(squash="relu"), ValueError, "squash must be one of"),
    ],
)
def test_bad_options(kwargs: dict, error: type[Exception], match: str) -> None:
    with pytest.raises(error, match=match):
        ParamTanh(2, **kwargs)


def _perturbed(module: th.nn.Module) -> th.nn.Module:
    with th.no_grad():
        for p in module.parameters():
            p.add_(th.randn_like(p) * 0.5)
    return module


@pytest.mark.parametrize("squash", ["tanh", "sigmoid"])
@pytest.mark.parametrize("branch_features", [None, 5])
def test_fused_param_head_matches_plain_reference(squash: str, branch_features: int | None) -> None:
    head = _perturbed(ParamTanh(3, branch_features=branch_features, k_range=(0.2, 8.0), squash=squash))  # type: ignore[arg-type]
    plain = PlainParamTanh(head)
    x = th.randn(32, 3, requires_grad=True)
    branch = x if branch_features is None else th.randn(32, 5, requires_grad=True)
    args = (x,) if branch_features is None else (x, branch)
    out, ref = head(*args), plain(*args)
    assert th.allclose(out, ref, atol=1e-6)
    weights = th.randn(32, 3)
    grads = th.autograd.grad(
        (out * weights).sum(),
        [x, head.branches.weight, head.branches.bias] + ([branch] if branch_features else []),
    )
    ref_grads = th.autograd.grad(
        (ref * weights).sum(), [x, *plain.parameters()] + ([branch] if branch_features else [])
    )
    assert th.allclose(grads[0], ref_grads[0], atol=1e-5)
    k_w, k_b, x0_w, x0_b = ref_grads[1:5]
    n = 3
    assert th.allclose(grads[1], th.cat((k_w, x0_w)), atol=1e-5)
    assert th.allclose(grads[2], th.cat((k_b, x0_b)), atol=1e-5)
    if branch_features:
        assert th.allclose(grads[3], ref_grads[5], atol=1e-5)
    k, x0 = head.activation_parameters(branch)
    k_ref, x0_ref = plain.activation_parameters(branch)
    assert th.allclose(k, k_ref, atol=1e-5) and th.allclose(x0, x0_ref, atol=1e-6) and k.shape == (32, n)


def test_fused_classic_head_matches_plain_reference() -> None:
    head = ClassicTanh(4)
    plain = PlainClassicTanh(head)
    x = th.randn(16, 4, requires_grad=True)
    out, ref = head(x), plain(x)
    assert th.allclose(out, ref, atol=1e-6)
    weights = th.randn(16, 4)
    grad_x, *grads = th.autograd.grad((out * weights).sum(), [x, *head.parameters()])
    ref_x, *ref_grads = th.autograd.grad((ref * weights).sum(), [x, *plain.parameters()])
    assert [name for name, _ in head.named_parameters()] == [
        "hidden.weight",
        "hidden.bias",
        "output.weight",
        "output.bias",
    ]
    assert th.allclose(grad_x, ref_x, atol=1e-6)
    for grad, ref_grad in zip(grads, ref_grads, strict=True):
        assert th.allclose(grad, ref_grad, atol=1e-6)


@pytest.mark.parametrize("weight_norm", [False, True])
def test_gradcheck_float64(weight_norm: bool) -> None:
    for squash in ("tanh", "sigmoid"):
        head = _perturbed(ParamTanh(2, branch_features=3, squash=squash, weight_norm=weight_norm).double())  # type: ignore[arg-type]
        x = th.randn(5, 2, dtype=th.float64, requires_grad=True)
        b = th.randn(5, 3, dtype=th.float64, requires_grad=True)
        assert th.autograd.gradcheck(lambda x, b, *_, head=head: head(x, b), (x, b, *head.parameters()))
    classic = _perturbed(ClassicTanh(3, weight_norm=weight_norm).double())
    x = th.randn(4, 3, dtype=th.float64, requires_grad=True)
    assert th.autograd.gradcheck(lambda x, *_: classic(x), (x, *classic.parameters()))


def test_any_leading_shape() -> None:
    head = ParamTanh(2)
    x = th.randn(3, 4, 2)
    assert head(x).shape == (3, 4, 2)
    assert th.allclose(head(x), th.tanh(x), atol=1e-6)
    assert ClassicTanh(2)(x).shape == (3, 4, 2)


@pytest.mark.parametrize("shape", [(2,), (3, 4, 2)])
def test_fused_heads_match_reference_for_unbatched_and_stacked_inputs(shape: tuple[int, ...]) -> None:
    head = _perturbed(ParamTanh(2, k_range=(0.2, 8.0)))
    classic = _perturbed(ClassicTanh(2))
    x = th.randn(*shape)
    assert head(x).shape == shape and classic(x).shape == shape
    assert th.allclose(head(x), PlainParamTanh(head)(x), atol=1e-6)
    assert th.allclose(classic(x), PlainClassicTanh(classic)(x), atol=1e-6)


def test_k_bounds_follow_the_dtype_and_stay_out_of_the_state_dict() -> None:
    head = _perturbed(ParamTanh(2, k_range=(0.5, 3.0)))
    assert set(head.state_dict()) == {"branches.weight", "branches.bias"}
    double = _perturbed(ParamTanh(2, k_range=(0.5, 3.0))).double()
    double.load_state_dict(head.state_dict())
    x = th.randn(8, 2, dtype=th.float64) * 50
    assert double._k_min.dtype == double._k_span.dtype == th.float64
    k, _ = double.activation_parameters(x)
    assert k.dtype == th.float64 and bool(((k >= 0.5) & (k <= 3.0)).all())
    assert th.allclose(double(x), head(x.float()).double(), atol=1e-5)
