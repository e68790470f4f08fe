"""FusedAdamStep: torch.optim.Adam(fused=True)'s step, bit for bit."""

import copy

import pytest
import torch

from torchrl_coach.trainers.adam_step import FusedAdamStep


def _net():
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(5, 16), torch.nn.Tanh(), torch.nn.Linear(16, 3))


def _train(net, zero_grad, step, optimizer, steps=12, start=0):
    generator = torch.Generator().manual_seed(start)
    for i in range(start, start + steps):
        if i == 6:  # a scheduler changing the learning rate is followed
            optimizer.param_groups[0]["lr"] = 3e-4
        zero_grad()
        x = torch.randn(7, 5, generator=generator)
        net(x).pow(2).mean().backward()
        step()


def _equal(a, b):
    return all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters(), strict=True))


def test_same_parameters_and_state_as_torch_adam():
    ref, net = _net(), _net()
    ref_opt = torch.optim.Adam(ref.parameters(), lr=1e-3, fused=True)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, fused=True)
    adam = FusedAdamStep(opt)
    _train(ref, lambda: ref_opt.zero_grad(set_to_none=True), ref_opt.step, ref_opt)
    _train(net, adam.zero_grad, adam.step, opt)
    assert _equal(ref, net)
    for sa, sb in zip(ref_opt.state.values(), opt.state.values(), strict=True):
        assert all(torch.equal(sa[k], sb[k]) for k in ("step", "exp_avg", "exp_avg_sq"))
    assert float(next(iter(opt.state.values()))["step"]) == 12


def test_after_load_state_dict_and_reset_it_steps_the_loaded_state():
    ref, net = _net(), _net()
    ref_opt = torch.optim.Adam(ref.parameters(), lr=1e-3, fused=True)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, fused=True)
    adam = FusedAdamStep(opt)
    _train(ref, lambda: ref_opt.zero_grad(set_to_none=True), ref_opt.step, ref_opt, steps=5)
    _train(net, adam.zero_grad, adam.step, opt, steps=5)
    saved = copy.deepcopy(opt.state_dict())
    _train(net, adam.zero_grad, adam.step, opt, steps=3, start=50)  # to be thrown away
    net.load_state_dict(ref.state_dict())
    opt.load_state_dict(saved)
    adam.reset()
    _train(ref, lambda: ref_opt.zero_grad(set_to_none=True), ref_opt.step, ref_opt, 4, 5)
    _train(net, adam.zero_grad, adam.step, opt, 4, 5)
    assert _equal(ref, net)


def test_refuses_what_it_does_not_reproduce():
    params = list(_net().parameters())
    with pytest.raises(ValueError, match="fused=True"):
        FusedAdamStep(torch.optim.Adam(params, lr=1e-3))
    with pytest.raises(ValueError, match="amsgrad"):
        FusedAdamStep(torch.optim.Adam(params, lr=1e-3, fused=True, amsgrad=True))
    with pytest.raises(ValueError, match="one parameter group"):
        FusedAdamStep(torch.optim.SGD(params, lr=1e-3))
