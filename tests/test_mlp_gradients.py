"""TanhMLPGradients: the closed-form gradient is autograd's, bit for bit."""

import pytest
import torch
from torch import nn
from torchrl.modules import MLP

from torchrl_coach import CoachUpdater, make_correction_buffer, make_human_model, make_policy
from torchrl_coach.objectives.common import half_squared_error
from torchrl_coach.trainers.mlp_gradients import TanhMLPGradients


def autograd_gradients(net, x, target):
    for p in net.parameters():
        p.grad = None
    loss = half_squared_error(net(x), target)
    loss.backward()
    return loss.detach(), [p.grad.clone() for p in net.parameters()]


# the thesis' policy and human model (Meta-World's relative observation: 6 values, 4
# actions; KUKA's sizes), and an MLP of one and of three hidden layers
NETWORKS = [
    ("policy", lambda: make_policy(6, 4).module, 6),
    ("human model", lambda: make_human_model(6, 4).module, 10),
    ("kuka policy", lambda: make_policy(9, 2).module, 9),
    (
        "one layer",
        lambda: MLP(
            in_features=3,
            out_features=2,
            num_cells=[],
            activation_class=nn.Tanh,
            activate_last_layer=True,
        ),
        3,
    ),  # noqa: E501
    (
        "three hidden",
        lambda: MLP(
            in_features=5,
            out_features=3,
            num_cells=[64, 32, 16],
            activation_class=nn.Tanh,
            activate_last_layer=True,
        ),
        5,
    ),  # noqa: E501
]


@pytest.mark.parametrize("name, factory, inputs", NETWORKS, ids=[n[0] for n in NETWORKS])
@pytest.mark.parametrize("rows", [1, 2, 20, 33])
def test_gradients_and_loss_equal_autograds_bit_for_bit(name, factory, inputs, rows):
    torch.manual_seed(rows)
    net = factory()
    grads = TanhMLPGradients.of(net)
    assert grads is not None
    for trial in range(3):  # the buffers and gradient tensors reused across calls
        x = torch.randn(rows, inputs) * (1 + trial)
        out_features = grads.layers[-1].out_features
        target = torch.randint(-1, 2, (rows, out_features)).float() * 0.9
        want_loss, want = autograd_gradients(net, x, target)
        activations = grads.forward(x)
        with torch.no_grad():
            assert torch.equal(activations[-1], net(x))
        loss = grads.half_squared_error_backward(activations, target)
        assert torch.equal(loss, want_loss)
        for (param_name, p), w in zip(net.named_parameters(), want):
            assert torch.equal(p.grad, w), (param_name, (p.grad - w).abs().max())


def test_gradient_tensors_are_kept_between_updates_and_remade_after_set_to_none():
    torch.manual_seed(0)
    net = make_policy(6, 4).module
    grads = TanhMLPGradients.of(net)
    x, target = torch.randn(20, 6), torch.zeros(20, 4)
    grads.half_squared_error_backward(grads.forward(x), target)
    kept = [p.grad for p in net.parameters()]
    grads.half_squared_error_backward(grads.forward(x * 2), target)
    assert all(p.grad is g for p, g in zip(net.parameters(), kept))  # written in place
    _, want = autograd_gradients(net, x * 2, target)  # leaves fresh autograd tensors
    for p in net.parameters():
        p.grad = None
    grads.half_squared_error_backward(grads.forward(x * 2), target)
    assert all(torch.equal(p.grad, w) for p, w in zip(net.parameters(), want))


def test_activations_of_other_batch_sizes_do_not_overwrite_each_other():
    net = make_human_model(6, 4).module
    grads = TanhMLPGradients.of(net)
    x20, x1 = torch.randn(20, 10), torch.randn(1, 10)
    out20 = grads.forward(x20)[-1].clone()
    grads.forward(x1)
    assert torch.equal(grads.forward(x20)[-1], out20)


@pytest.mark.parametrize(
    "network",
    [
        MLP(in_features=3, out_features=2, num_cells=[8], activation_class=nn.ReLU),
        MLP(in_features=3, out_features=2, num_cells=[8], activation_class=nn.Tanh),  # linear out
        nn.Sequential(nn.Linear(3, 8), nn.Tanh(), nn.LayerNorm(8), nn.Tanh()),
        nn.Sequential(nn.Linear(3, 8, bias=False), nn.Tanh()),
        nn.Sequential(nn.Linear(3, 8), nn.Tanh()).half(),
        nn.Linear(3, 8),
        None,
    ],
    ids=["relu", "no last tanh", "layer norm", "no bias", "float16", "not sequential", "none"],
)
def test_other_networks_are_refused(network):
    assert TanhMLPGradients.of(network) is None
    if network is not None:
        with pytest.raises(ValueError, match="Linear layers each followed by Tanh"):
            TanhMLPGradients(network)


def test_an_updater_with_other_networks_keeps_autograd_on_its_fast_path():
    from tensordict.nn import TensorDictModule

    torch.manual_seed(0)
    relu = MLP(in_features=5, out_features=3, num_cells=[16], activation_class=nn.ReLU)
    updater = CoachUpdater(
        "d_coach",
        policy=TensorDictModule(relu, ["observation"], ["action"]),
        buffer=make_correction_buffer(100, batch_size=2),
        error_magnitude=0.1,
    )
    assert updater.fast_path.networks and not updater.fast_path.gradients


# --- stacked runs ---------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("runs", ["all", "some"])
@pytest.mark.parametrize("rows", [1, 20])
@pytest.mark.parametrize("which", ["policy", "human model"])
def test_stacked_gradients_and_losses_equal_autograds_bit_for_bit(dtype, runs, rows, which):
    from torchrl_coach.modules.stacked import StackedMLP
    from torchrl_coach.trainers.mlp_gradients import StackedTanhMLPGradients

    torch.manual_seed(rows)
    make, inputs = (make_policy, 6) if which == "policy" else (make_human_model, 10)
    net = StackedMLP([make(6, 4).to(dtype) for _ in range(5)])
    closed_form = StackedTanhMLPGradients.of(net)
    chosen = None if runs == "all" else torch.tensor([1, 4])
    count = 5 if chosen is None else 2
    # some runs: their parameters selected (copies), as an update of a few runs takes them
    params = net.params if chosen is None else [p.index_select(0, chosen) for p in net.params]
    for trial in range(2):
        x = torch.randn(count, rows, inputs, dtype=dtype) * (1 + trial)
        target = torch.randint(-1, 2, (count, rows, 4)).to(dtype) * 0.9
        leaves = net.leaves(chosen)
        want = half_squared_error(net(leaves, x), target, run_dims=1)
        want_grads = torch.autograd.grad(want.sum(), leaves)
        loss, grads = closed_form.half_squared_error_backward(
            params, closed_form.forward(params, x), target
        )
        assert torch.equal(loss, want.detach())
        for got, expected in zip(grads, want_grads):
            assert torch.equal(got, expected)


@pytest.mark.parametrize("method", ["d_coach", "bd_coach"])
def test_vectorized_updater_trains_the_same_with_and_without_the_closed_form(method):
    """float32, 6 runs: steps where few runs update (their parameters selected) and where
    most do (every run computed, the others on padding) both occur."""
    from tensordict import TensorDict

    from torchrl_coach.data.stacked import StackedCorrectionBuffer
    from torchrl_coach.trainers.vectorized import VectorizedCoachUpdater

    def build(closed_form):
        torch.manual_seed(0)
        return VectorizedCoachUpdater(
            method,
            policies=[make_policy(6, 4) for _ in range(6)],
            human_models=[make_human_model(6, 4) for _ in range(6)],
            buffer=StackedCorrectionBuffer(
                6, 50, batch_size=4, generators=[torch.Generator().manual_seed(s) for s in range(6)]
            ),
            error_magnitude=0.1,
            buffer_sampling_rate=3,
            closed_form=closed_form,
        )

    updaters = [build(True), build(False)]
    assert updaters[0]._whole.gradients(updaters[0].policy_net) is not None
    assert updaters[1]._whole.gradients(updaters[1].policy_net) is None
    g = torch.Generator().manual_seed(1)
    sizes = set()
    for t in range(60):
        td = TensorDict(
            observation=torch.randn(6, 6, generator=g),
            action=torch.rand(6, 4, generator=g) * 2 - 1,
            batch_size=[6],
        )
        rate = 0.2 if t % 2 else 0.9  # few runs corrected, then most
        h = torch.randint(-1, 2, (6, 4), generator=g).float()
        td["next", "feedback"] = h * (torch.rand(6, 1, generator=g) < rate)
        infos = [u.step(td) for u in updaters]
        sizes.add(int(infos[0]["single_update"].sum()))
        for key in infos[0]:
            assert torch.equal(infos[0][key], infos[1][key])
    assert min(sizes) < 3 and max(sizes) >= 3  # both the selected and the padded updates
    nets = ["policy_net"] + (["human_model_net"] if method == "bd_coach" else [])
    for name in nets:
        for a, b in zip(getattr(updaters[0], name).params, getattr(updaters[1], name).params):
            assert torch.equal(a, b)
    losses = [u.pop_losses() for u in updaters]
    assert losses[0].keys() == losses[1].keys()
    assert all(torch.equal(losses[0][k], losses[1][k]) for k in losses[0])
