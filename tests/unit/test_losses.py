"""Each equation of the paper against a value computed by hand."""

import math

import pytest
import torch

from qdffdt_bench.algo import losses

# every test here compares two computations of floats: `nox -s kernels` reruns them at lower kernel levels
pytestmark = pytest.mark.kernels


def test_expectile_loss_eq2():
    # u = [2, -1], σ = 0.7: weights |0.7 − 0| = 0.7 and |0.7 − 1| = 0.3 → mean(0.7·4, 0.3·1) = 1.55
    assert math.isclose(losses.expectile_loss(torch.tensor([2.0, -1.0]), 0.7).item(), 1.55, rel_tol=1e-6)
    # σ = 0.5 is half the MSE
    u = torch.tensor([1.0, -3.0])
    assert math.isclose(losses.expectile_loss(u, 0.5).item(), 0.5 * (1 + 9) / 2, rel_tol=1e-6)


def test_expectile_upper_expectile_exceeds_mean():
    """Minimising Eq. 2 with σ = 0.9 over a constant puts it above the sample mean (towards the max)."""
    x = torch.tensor([0.0, 1.0, 2.0, 10.0])
    m = torch.zeros((), requires_grad=True)
    opt = torch.optim.SGD([m], lr=0.1)
    for _ in range(2000):
        opt.zero_grad()
        losses.expectile_loss(x - m, 0.9).backward()
        opt.step()
    assert x.mean() < m.item() < x.max()


def test_alpha_loss_eq3_value_and_gradient_sign():
    alpha = torch.tensor([0.5, 0.8], requires_grad=True)
    v, rtg = torch.tensor([3.0, 1.0]), torch.tensor([1.0, 2.0])
    loss = losses.alpha_loss(alpha, v, rtg, temperature=10.0)
    # (0.5·max(2, 0)/10 + 0.8·max(−1, 0)/10) / 2 = 0.05
    assert math.isclose(loss.item(), 0.05, rel_tol=1e-6)
    loss.backward()
    # V > R̂: positive gradient, so descent lowers α; V ≤ R̂: the term vanishes
    assert math.isclose(alpha.grad[0].item(), 2.0 / 10 / 2, rel_tol=1e-6)
    assert alpha.grad[1].item() == 0.0


def test_alpha_loss_does_not_train_v():
    v = torch.tensor([3.0], requires_grad=True)
    losses.alpha_loss(torch.tensor([0.5], requires_grad=True), v, torch.tensor([0.0]), 1.0).backward()
    assert v.grad is None


def test_alpha_hat():
    assert math.isclose(losses.alpha_hat(torch.tensor(1.0), 0.3).item(), 1.0)
    assert math.isclose(losses.alpha_hat(torch.tensor(0.0), 0.3).item(), 0.3, rel_tol=1e-6)
    assert math.isclose(losses.alpha_hat(torch.tensor(0.5), 0.3).item(), 0.65, rel_tol=1e-6)


def test_nstep_targets_full_window():
    # K = 3, γ = 0.5, r = [1, 2, 3], bootstrap 8: Q̂_0 = 1 + .5·2 + .25·3 + .125·8 = 3.75
    y = losses.nstep_targets(torch.tensor([[1.0, 2.0, 3.0]]), torch.ones(1, 3), torch.zeros(1),
                             torch.tensor([8.0]), 0.5)
    assert torch.allclose(y, torch.tensor([[3.75, 5.5, 7.0]]))


def test_nstep_targets_trajectory_ends_inside_window():
    rew, mask = torch.tensor([[1.0, 2.0, 0.0]]), torch.tensor([[1.0, 1.0, 0.0]])
    # terminal after step 1: no bootstrap → Q̂_1 = 2, Q̂_0 = 1 + .5·2 = 2, padding 0
    y = losses.nstep_targets(rew, mask, torch.ones(1), torch.tensor([100.0]), 0.5)
    assert torch.allclose(y, torch.tensor([[2.0, 2.0, 0.0]]))
    # time-out after step 1: bootstrap from the state after it → Q̂_1 = 2 + .5·4 = 4, Q̂_0 = 1 + .5·4 = 3
    y = losses.nstep_targets(rew, mask, torch.zeros(1), torch.tensor([4.0]), 0.5)
    assert torch.allclose(y, torch.tensor([[3.0, 4.0, 0.0]]))


def test_onestep_targets():
    y = losses.onestep_targets(torch.tensor([1.0, 2.0]), torch.tensor([0.0, 1.0]), torch.tensor([10.0, 10.0]), 0.9)
    assert torch.allclose(y, torch.tensor([10.0, 2.0]))


def test_critic_loss_masks_padding():
    q1, q2 = torch.tensor([[1.0, 5.0]]), torch.tensor([[2.0, 5.0]])
    y, mask = torch.tensor([[0.0, 0.0]]), torch.tensor([[1.0, 0.0]])
    assert math.isclose(losses.critic_loss(q1, q2, y, mask).item(), 1.0 + 4.0)


def test_q_normalisation_eq8():
    q = torch.tensor([[2.0, -4.0, 100.0]], requires_grad=True)
    mask = torch.tensor([[1.0, 1.0, 0.0]])
    term = losses.q_improvement(q, mask)
    assert math.isclose(term.item(), 1.0 / 3.0, rel_tol=1e-6)  # −(−1)/3
    term.backward()
    # mean|Q| is detached: the gradient is −1/(n·mean|Q|) on valid entries, 0 on padding
    assert torch.allclose(q.grad, torch.tensor([[-1 / 6, -1 / 6, 0.0]]))
    # scale-free: multiplying Q by 10 leaves the term unchanged (TD3+BC normalisation)
    assert math.isclose(losses.q_improvement(10 * q.detach(), mask).item(), 1.0 / 3.0, rel_tol=1e-6)


def test_policy_loss_lambda_weights_bc():
    bc, qt = torch.tensor(2.0), torch.tensor(-0.5)
    assert math.isclose(losses.policy_loss(bc, qt, 0.3).item(), 0.3 * 2.0 - 0.5, rel_tol=1e-6)
    assert losses.policy_loss(bc, None, 0.3).item() == 2.0  # no Q: plain BC (Eq. 6)


def test_bc_loss_continuous_and_discrete():
    pred, tgt = torch.tensor([[[1.0, 1.0], [0.0, 0.0]]]), torch.tensor([[[0.0, 2.0], [5.0, 5.0]]])
    mask = torch.tensor([[1.0, 0.0]])
    assert math.isclose(losses.bc_loss(pred, tgt, mask, False).item(), 1.0)  # mean over dims of [1, 1]
    logits = torch.tensor([[[0.0, 0.0], [9.0, -9.0]]])
    ce = losses.bc_loss(logits, torch.tensor([[1, 1]]), mask, True)
    assert math.isclose(ce.item(), math.log(2), rel_tol=1e-6)


def test_the_q_terms_weight_under_warm_up_and_ramp():
    """Issue 45's options (off = the paper's w ≡ 1): w = 0 for the warm-up's steps, then (step − warmup + 1) / ramp
    up to 1; L_π = λ·L_BC + w·L_Q (Eq. 8 with the weight), and w = 1 gives Eq. 8 exactly."""
    assert [losses.q_weight(s, 0, 0) for s in (0, 5)] == [1.0, 1.0]
    assert [losses.q_weight(s, 3, 0) for s in (0, 2, 3, 10)] == [0.0, 0.0, 1.0, 1.0]
    assert [losses.q_weight(s, 2, 4) for s in (0, 1, 2, 3, 4, 5, 6, 100)] == [0.0, 0.0, 0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
    bc, q = torch.tensor(2.0), torch.tensor(-3.0)
    assert losses.policy_loss(bc, q, 0.5, 0.25).item() == 0.5 * 2.0 + 0.25 * -3.0
    assert losses.policy_loss(bc, q, 0.5).item() == losses.policy_loss(bc, q, 0.5, 1.0).item() == 1.0 - 3.0
