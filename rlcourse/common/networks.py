"""Small torch building blocks shared by the deep RL algorithms."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn


def mlp(in_dim: int, out_dim: int, hidden: Sequence[int], activation=nn.ReLU) -> nn.Sequential:
    """A fully connected network: in → hidden… → out, with ``activation`` between layers."""
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layers += [nn.Linear(last, width), activation()]
        last = width
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


@torch.no_grad()
def soft_update(target_net: nn.Module, online_net: nn.Module, tau: float) -> None:
    """Polyak averaging θ′ ← τθ + (1−τ)θ′, in place (τ = 1 copies).

    Either network may also be given as the list of its parameters: collecting them from a
    module costs more than the update itself for small networks, so an agent that updates
    every env step keeps the lists."""
    if not 0.0 <= tau <= 1.0:
        raise ValueError(f"tau must be in [0, 1], got {tau}")
    targets, onlines = _parameter_list(target_net), _parameter_list(online_net)
    if len(targets) != len(onlines):
        raise ValueError(f"target_net has {len(targets)} parameters, online_net {len(onlines)}")
    for target, online in zip(targets, onlines, strict=True):
        if tau == 1.0:
            target.copy_(online)
        else:
            target.lerp_(online, tau)


def _parameter_list(net) -> list[torch.Tensor]:
    return list(net.parameters()) if isinstance(net, nn.Module) else list(net)


class FlatParameters:
    """Every parameter of ``net`` re-homed as a view into one contiguous tensor, ``self.data``
    (a leaf ``nn.Parameter``), with the gradients likewise in one tensor, ``self.data.grad``.

    Why: a small network on a CPU spends more time in per-tensor calls than in arithmetic.
    Zeroing the gradients, clipping their norm, an Adam step and a Polyak update each become
    one operation on one tensor instead of one per parameter (docs/benchmarks.md, "Where an
    update's time goes"). The network is unchanged to its users: its parameters keep their
    names, shapes and values, ``state_dict``/``load_state_dict`` work, and backward
    accumulates into the flat gradient (autograd adds in place into an existing ``.grad``).
    Build it before any optimizer or :class:`NumpyMLP` that should see the new parameters.
    """

    def __init__(self, net: nn.Module, requires_grad: bool = True) -> None:
        params = [p for m in net.modules() for p in m._parameters.values() if p is not None]
        flat = torch.empty(sum(p.numel() for p in params))
        grad = torch.zeros_like(flat) if requires_grad else None
        offset = 0
        for module in net.modules():
            for name, old in list(module._parameters.items()):
                if old is None:
                    continue
                span = slice(offset, offset + old.numel())
                view = flat[span].view_as(old)
                view.copy_(old.detach())
                new = nn.Parameter(view, requires_grad=requires_grad)  # shares flat's storage
                if grad is not None:
                    new.grad = grad[span].view_as(old)
                module._parameters[name] = new
                offset += old.numel()
        self.data = nn.Parameter(flat, requires_grad=requires_grad)
        self.data.grad = grad

    def zero_grad(self) -> None:
        self.data.grad.zero_()

    @torch.no_grad()
    def clip_grad_norm_(self, max_norm: float) -> float:
        """Scale the gradient to norm ≤ ``max_norm``; returns the norm before. The arithmetic of
        ``torch.nn.utils.clip_grad_norm_`` (coefficient max_norm / (norm + 1e-6), at most 1),
        to the bit, written out because that function's grouping of tensors by device and dtype
        costs about ten times the work on one tensor. The coefficient is computed in float32
        numpy scalars, as torch computes it (``x / t`` is ``t.reciprocal() * x``), since
        arithmetic on 0-d tensors costs several µs per operation."""
        grad = self.data.grad
        norm = np.float32(torch.linalg.vector_norm(grad).item())
        coefficient = np.float32(max_norm) * (np.float32(1.0) / (norm + np.float32(1e-6)))
        if coefficient < 1.0:  # torch multiplies by min(coefficient, 1); × 1 changes nothing
            grad.mul_(float(coefficient))
        return float(norm)


def zero_subnormal_moments_(optimizer: torch.optim.Optimizer) -> None:
    """Set the entries of Adam's moment estimates (``exp_avg``, ``exp_avg_sq``) below the
    smallest normal float (1.2e-38 in float32) to zero, in place.

    Where a gradient stays zero (a dead ReLU unit) the first moment shrinks by β₁ per step into
    the subnormal range and stops a few units above zero, where the step m ← m + (1 − β₁)(0 − m)
    rounds back to m (at 4 × 2⁻¹⁴⁹ ≈ 5.6e-45 for β₁ = 0.9); every later step then computes on
    subnormals, which CPUs handle many times slower. ``torch.set_flush_denormal`` flushes them,
    but only in the thread that calls it: with 2 torch threads the other thread's half of every
    operation keeps them. This sweep reaches every entry whatever thread computed it, which no
    torch setting does.
    """
    for state in optimizer.state.values():
        for key in ("exp_avg", "exp_avg_sq"):
            moment = state.get(key)
            if moment is not None:
                moment.masked_fill_(moment.abs() < torch.finfo(moment.dtype).tiny, 0.0)


def activation_backward(grad: torch.Tensor, output: torch.Tensor, relu: bool) -> torch.Tensor:
    """∂L/∂(pre-activation) from ∂L/∂(output) and the layer's output y: grad·[y > 0] for a ReLU,
    grad·(1 − y²) for a tanh (what autograd computes for them, rounded as it rounds them)."""
    if relu:
        return grad.masked_fill(output <= 0, 0.0)
    return grad * torch.addcmul(torch.ones(()), output, output, value=-1)  # 1 − y² in one fused step, as autograd


class MLPBackprop:
    """The forward pass of an :func:`mlp` (Linear layers with ReLU or Tanh between them) that
    keeps each layer's output, and its backward pass written out: for a layer
    z = h Wᵀ + b, ∂L/∂W = (∂L/∂z)ᵀ h, ∂L/∂b = Σ_batch ∂L/∂z, ∂L/∂h = (∂L/∂z) W, and through
    the activation ∂L/∂z = ∂L/∂a · 1[a > 0] (ReLU) or · (1 − a²) (Tanh).

    Why by hand: for a network this small, autograd's per-operation bookkeeping (recording
    the graph, running its engine) costs several times the arithmetic on a CPU (a DQN update
    on a 64-64 net: docs/benchmarks.md, "Where an update's time goes"). The kernels are the
    ones autograd calls, so the gradients equal autograd's (tests/test_common.py). The
    parameters and their ``.grad`` are used in place, so an optimizer, :class:`FlatParameters`
    or ``load_state_dict`` sees the same tensors; ``backward`` *overwrites* each ``.grad``
    (it does not accumulate) and needs every ``.grad`` allocated (FlatParameters does).
    """

    def __init__(self, net: nn.Module) -> None:
        layers = list(net) if isinstance(net, nn.Sequential) else []
        linear, activations = layers[0::2], [type(m) for m in layers[1::2]]
        if (not layers or not all(isinstance(m, nn.Linear) for m in linear) or len(linear) != len(activations) + 1
                or not all(a in (nn.ReLU, nn.Tanh) for a in activations)):
            raise ValueError("MLPBackprop needs an nn.Sequential of Linear layers with ReLU or Tanh between "
                             f"them (as rlcourse.common.networks.mlp builds), got {net}")
        self.trainable = any(p.requires_grad for p in net.parameters())
        if self.trainable and any(p.grad is None for p in net.parameters()):
            raise ValueError("MLPBackprop writes into each parameter's .grad: allocate them first "
                             "(e.g. with FlatParameters(net))")
        # The tensors themselves, looked up once (a module attribute costs more than a small
        # kernel); in-place changes show through, so build this after FlatParameters.
        self.weights = [m.weight.detach() for m in linear]
        self.weights_t = [w.t() for w in self.weights]
        self.biases = [m.bias.detach() for m in linear]
        self.grads = [(m.weight.grad, m.bias.grad) for m in linear] if self.trainable else None
        self.relu = [a is nn.ReLU for a in activations]

    @torch.no_grad()
    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """[x, a₁, …, output]: the input and every layer's output after its activation."""
        outputs = [x]
        last = len(self.weights) - 1
        for i, (weight_t, bias) in enumerate(zip(self.weights_t, self.biases, strict=True)):
            x = torch.addmm(bias, x, weight_t)
            if i < last:
                x = x.relu_() if self.relu[i] else x.tanh_()
            outputs.append(x)
        return outputs

    @torch.no_grad()
    def backward(self, outputs: list[torch.Tensor], grad_output: torch.Tensor) -> None:
        """Set every parameter's ``.grad`` to ∂L/∂θ, given ``outputs`` from :meth:`forward` and
        ``grad_output`` = ∂L/∂(network output), of the output's shape."""
        if self.grads is None:
            raise ValueError("MLPBackprop.backward needs a network whose parameters require gradients")
        grad = grad_output
        for i in range(len(self.weights) - 1, -1, -1):
            weight_grad, bias_grad = self.grads[i]
            torch.mm(grad.t(), outputs[i], out=weight_grad)
            torch.sum(grad, 0, out=bias_grad)
            if i:
                grad = torch.mm(grad, self.weights[i])
                grad = activation_backward(grad, outputs[i], self.relu[i - 1])


class NumpyMLP:
    """A numpy mirror of an :func:`rlcourse.common.networks.mlp` for *acting* (no gradients).

    On one CPU thread with a batch of a few observations, torch's per-operation overhead is
    several times the arithmetic (about 170 µs against 25 µs for a 4-64-64-2 tanh net), and
    acting is one forward pass per env step. The mirror holds numpy *views* of the
    parameters' storage, not copies, so every in-place change (an optimizer step, fused or
    not, or ``load_state_dict``) shows through at once, and an update costs the mirror
    nothing; it rebinds only if a parameter's storage moves (``p.data = ...``). Networks
    with other layers than Linear, Tanh and ReLU run in torch.
    """

    # Each takes ``out``: after a Linear layer the activation overwrites the layer's own output.
    _ACTIVATIONS = {nn.Tanh: np.tanh, nn.ReLU: lambda x, out=None: np.maximum(x, 0.0, out=out)}

    def __init__(self, net: nn.Module) -> None:
        self.net = net
        self.params = list(net.parameters())
        supported = isinstance(net, nn.Sequential) and all(
            isinstance(m, nn.Linear) or type(m) in self._ACTIVATIONS for m in net)
        self._layers: list | None = [] if supported else None
        self._storage: list[int] | None = None

    def _bind(self) -> None:
        self._layers = [
            (m.weight.detach().numpy().T, m.bias.detach().numpy()) if isinstance(m, nn.Linear)
            else self._ACTIVATIONS[type(m)]
            for m in self.net
        ]
        self._storage = [p.data_ptr() for p in self.params]

    def __call__(self, x) -> np.ndarray:
        """``net(x)`` for ``x`` [B, in] → [B, out] float32 numpy."""
        x = np.asarray(x, dtype=np.float32)
        if self._layers is None:
            with torch.no_grad():
                return self.net(torch.from_numpy(x)).numpy()
        if self._storage != [p.data_ptr() for p in self.params]:
            self._bind()
        # In place where the array is the mirror's own (a Linear layer's output): the same
        # numbers as x @ W + b and act(x), with fewer temporaries for a cache a gradient step
        # has just emptied (acting follows one every env step).
        owned = False
        for layer in self._layers:
            if isinstance(layer, tuple):
                x = x @ layer[0]
                x += layer[1]
                owned = True
            else:
                x = layer(x, out=x if owned else None)
        return x


def _per_member(x: torch.Tensor, n: int) -> torch.Tensor:
    """An ensemble layer's input as [n, B, in]: a shared [B, in] input is expanded (a view)."""
    return x.expand(n, *x.shape) if x.ndim == 2 else x


class EnsembleMLP(nn.Module):
    """``n`` independent MLPs of one shape, evaluated together: one batched matmul per layer.

    TD3 and SAC keep two critics that see the same inputs. Running them as two networks costs
    twice the per-operation overhead, which on a CPU with 256-wide layers is a large part of
    an update; stacking their weights as [n, in, out] and using ``torch.baddbmm`` halves the
    number of operations (measured in docs/benchmarks.md). Each member is initialised as
    ``nn.Linear`` would be, U(−1/√in, 1/√in), from the global torch generator.
    """

    def __init__(self, n: int, in_dim: int, out_dim: int, hidden: Sequence[int], activation=nn.ReLU) -> None:
        super().__init__()
        if n < 1:
            raise ValueError(f"an ensemble needs at least one member, got {n}")
        self.n = int(n)
        sizes = [in_dim, *hidden, out_dim]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            bound = 1.0 / float(np.sqrt(fan_in))
            self.weights.append(nn.Parameter(torch.empty(self.n, fan_in, fan_out).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(self.n, 1, fan_out).uniform_(-bound, bound)))
        self.activation = activation()

    def forward(self, x: torch.Tensor, member: int | None = None) -> torch.Tensor:
        """``x`` [B, in] (shared by all members) → [n, B, out]; with ``member`` only that
        member's output, [B, out]."""
        last = len(self.weights) - 1
        if member is not None:
            for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
                x = torch.addmm(b[member], x, w[member])
                if i < last:
                    x = self.activation(x)
            return x
        x = _per_member(x, self.n)
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if w.shape[2] == 1:
                # A critic's scalar output: baddbmm runs [B, in] × [in, 1] per member as a
                # slow matrix-vector product (~190 µs against ~50 µs for this broadcast
                # multiply and sum at B = 256, in = 256, on this project's CPU). In float32
                # even under bfloat16 autocast, whose hidden layers arrive here in bf16: a
                # Q-value of ~100 would have a bf16 resolution of 0.5.
                x = (x.float() * w.transpose(1, 2)).sum(2, keepdim=True) + b
            else:
                x = torch.baddbmm(b, x, w)
            if i < last:
                x = self.activation(x)
        return x


class EnsembleBackprop:
    """The forward pass of an :class:`EnsembleMLP` that keeps each layer's output, and its
    backward pass written out: :class:`MLPBackprop`'s chain rule for every member at once
    (one batched product per layer), with the ensemble's scalar output layer q = Σ_j h_j w_j + b
    differentiated as the broadcast multiply it is (∂L/∂w = Σ_batch ∂L/∂q · h,
    ∂L/∂h = ∂L/∂q · wᵀ).

    Why by hand: TD3's and SAC's critics are updated every env step, and autograd's engine
    with its gradient accumulation (zero the flat gradient, then add each layer's gradient into
    it) cost about a tenth of a 256-256 critic update on one CPU thread when this was written
    (2.27 ms against 2.06 ms by hand; whole updates: docs/benchmarks.md, "Where an update's
    time goes"). The kernels and their order are the ones autograd runs for
    :meth:`EnsembleMLP.forward`, so the numbers are autograd's (tests/test_common.py).

    Two uses: :meth:`backward` writes ∂L/∂θ of every member into the parameters' ``.grad``
    (overwriting it; every ``.grad`` must exist, as :class:`FlatParameters` makes them), for the
    critics' own loss; :meth:`differentiable` is the network as one autograd node that passes
    gradients to its input only, for an actor's loss through the critics (whose weights then
    get no gradient and cost none).
    """

    def __init__(self, net: EnsembleMLP) -> None:
        if not isinstance(net, EnsembleMLP) or type(net.activation) not in (nn.ReLU, nn.Tanh):
            raise ValueError(f"EnsembleBackprop needs an EnsembleMLP with ReLU or Tanh activations, got {net!r}")
        self.n = net.n
        # The Parameter objects themselves: FlatParameters re-homes their storage (p.data = ...),
        # which shows through these references (a .detach() view taken before would not).
        self.weights = list(net.weights)
        self.biases = list(net.biases)
        self.relu = isinstance(net.activation, nn.ReLU)

    def _activate(self, x: torch.Tensor) -> torch.Tensor:
        return x.relu_() if self.relu else x.tanh_()

    def _activation_backward(self, grad: torch.Tensor, output: torch.Tensor) -> torch.Tensor:
        return activation_backward(grad, output, self.relu)

    @torch.no_grad()
    def forward(self, x: torch.Tensor, member: int | None = None) -> list[torch.Tensor]:
        """[x, a₁, …, output] for ``x`` [B, in]: the outputs [n, B, ·] of every member, or with
        ``member`` that member's alone, [B, ·] (as :meth:`EnsembleMLP.forward`)."""
        outputs = [x]
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if member is not None:
                x = torch.addmm(b[member], x, w[member])
            elif w.shape[2] == 1:
                x = (x * w.transpose(1, 2)).sum(2, keepdim=True) + b
            else:
                x = torch.baddbmm(b, _per_member(x, self.n), w)
            if i < last:
                x = self._activate(x)
            outputs.append(x)
        return outputs

    @torch.no_grad()
    def backward(self, outputs: list[torch.Tensor], grad_output: torch.Tensor) -> None:
        """Set every member's ``.grad`` to ∂L/∂θ, given ``outputs`` of :meth:`forward` (all
        members) and ``grad_output`` = ∂L/∂(output), [n, B, out]."""
        grad = grad_output
        for i in range(len(self.weights) - 1, -1, -1):
            w, b, x = self.weights[i], self.biases[i], outputs[i]
            torch.sum(grad, 1, keepdim=True, out=b.grad)
            if w.shape[2] == 1:
                w.grad.transpose(1, 2).copy_((grad * x).sum(1, keepdim=True))
            else:
                torch.bmm(_per_member(x, self.n).transpose(1, 2), grad, out=w.grad)
            if i:
                grad = grad * w.transpose(1, 2) if w.shape[2] == 1 else torch.bmm(grad, w.transpose(1, 2))
                grad = self._activation_backward(grad, outputs[i])

    @torch.no_grad()
    def input_grad(self, outputs: list[torch.Tensor], grad_output: torch.Tensor,
                   member: int | None = None) -> torch.Tensor:
        """∂L/∂x [B, in] (summed over members, whose input x is shared), given ``outputs`` of
        :meth:`forward` with the same ``member`` (only ``outputs[1:-1]`` are read) and
        ``grad_output`` = ∂L/∂(output). No parameter's gradient is touched."""
        grad = grad_output
        for i in range(len(self.weights) - 1, -1, -1):
            w = self.weights[i]
            if member is not None:
                grad = torch.mm(grad, w[member].t())
            elif w.shape[2] == 1:
                grad = grad * w.transpose(1, 2)
            else:
                grad = torch.bmm(grad, w.transpose(1, 2))
            if i:
                grad = self._activation_backward(grad, outputs[i])
        return grad if member is not None else grad.sum(0)

    def differentiable(self, x: torch.Tensor, member: int | None = None) -> torch.Tensor:
        """The network's output at ``x``, as :meth:`EnsembleMLP.forward` gives it, in a graph
        whose one node passes gradients to ``x`` through :meth:`input_grad` (the weights get
        none)."""
        return _ThroughInput.apply(x, self, member)


class _ThroughInput(torch.autograd.Function):
    """An :class:`EnsembleBackprop` as one autograd node, differentiable in its input only."""

    @staticmethod
    def forward(ctx, x, backprop: EnsembleBackprop, member):
        outputs = backprop.forward(x, member)
        # The hidden outputs only: input_grad needs neither the input nor the output, and
        # keeping the output here would tie it to its own graph node.
        ctx.backprop, ctx.member, ctx.hidden = backprop, member, [None, *outputs[1:-1], None]
        return outputs[-1]

    @staticmethod
    def backward(ctx, grad_output):
        return ctx.backprop.input_grad(ctx.hidden, grad_output, ctx.member), None, None
