"""The learner's pieces on hand-made numbers: masked Double-DQN target, n-step returns, DQfD margin, acting."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from export.dqn import PROFILES, Agent, DQNConfig, margin_loss, masked_double_q_target, masked_greedy, profile
from export.network import NetConfig
from export.replay import Replay, nstep_return

torch.set_num_threads(1)


def test_masked_double_dqn_target_ignores_invalid_actions():
    q_online = torch.tensor([[9.0, 1.0, 2.0, 0.5], [0.0, 5.0, 1.0, 7.0]])
    q_target = torch.tensor([[100.0, 3.0, 4.0, -1.0], [0.0, 6.0, 2.0, 50.0]])
    mask = torch.tensor([[0, 1, 1, 1], [1, 1, 1, 0]], dtype=torch.bool)   # the largest online Q is invalid
    y = masked_double_q_target(q_online, q_target, mask, torch.tensor([1.0, 0.5]), torch.tensor([0.9, 0.0]))
    # row 0: online argmax over valid {1,2,3} is 2 -> target 4.0; row 1: terminal (discount 0)
    assert torch.allclose(y, torch.tensor([1.0 + 0.9 * 4.0, 0.5]))
    unmasked = masked_double_q_target(q_online, q_target, torch.ones_like(mask), torch.tensor([1.0, 0.5]),
                                      torch.tensor([0.9, 1.0]))
    assert torch.allclose(unmasked, torch.tensor([1.0 + 0.9 * 100.0, 0.5 + 50.0]))


def test_masked_target_with_nothing_valid_falls_back_to_all_actions():
    y = masked_double_q_target(torch.tensor([[1.0, 3.0]]), torch.tensor([[10.0, 20.0]]),
                               torch.zeros(1, 2, dtype=torch.bool), torch.tensor([0.0]), torch.tensor([1.0]))
    assert float(y) == 20.0


def test_margin_loss_hand_example():
    q = torch.tensor([[1.0, 2.0, 0.5, 3.0]])
    mask = torch.tensor([[1, 1, 1, 0]], dtype=torch.bool)          # action 3 (highest) invalid: not in the max
    loss = margin_loss(q, torch.tensor([0]), mask, 0.8)
    # max over valid of Q + l: [1.0, 2.8, 1.3] -> 2.8 ; minus Q(a_E) = 1.0
    assert torch.allclose(loss, torch.tensor([1.8]))
    # the expert already ahead by more than the margin: zero loss
    assert float(margin_loss(torch.tensor([[5.0, 2.0, 0.5, 3.0]]), torch.tensor([0]), mask, 0.8)) == 0.0


def test_masked_greedy_and_epsilon_acting_stay_valid():
    q = np.array([5.0, 1.0, 2.0])
    assert masked_greedy(q, np.array([0, 1, 1])) == 2 and masked_greedy(q, np.zeros(3)) == 0
    agent = Agent(DQNConfig(), NetConfig("small", gru=True))
    rng = np.random.default_rng(0)
    mask = np.zeros(81, np.int8)
    mask[[4, 40, 77]] = 1
    frame = np.full((1, 84, 84), 127, np.uint8)
    h = np.zeros(128, np.float32)
    acts = {agent.act(frame, mask, h, 1.0, rng)[0] for _ in range(60)}
    assert acts == {4, 40, 77}
    a, h_out, q = agent.act(frame, mask, h, 0.0, rng)
    assert a == [4, 40, 77][int(np.argmax(q[[4, 40, 77]]))] and h_out.shape == (128,) and np.abs(h_out).sum() > 0


def _episode(rep, rewards, terminated, start=0):
    hs = rep.h.shape[1]
    frames = [np.full((84, 84), start + k, np.uint8) for k in range(len(rewards) + 1)]
    for k, r in enumerate(rewards):
        last = k == len(rewards) - 1
        rep.add(frames[k], np.ones(81), np.full(hs, start + k), k, r, terminated and last,
                (not terminated) and last, frames[k + 1], np.ones(81), np.full(hs, start + k + 1))


def test_nstep_return_hand_sequence():
    assert nstep_return(np.array([1.0, 2.0, 4.0]), np.zeros(3), np.zeros(3), 0.5) == (1 + 1 + 1, 3, True)
    assert nstep_return(np.array([1.0, 2.0, 4.0]), np.array([0, 1, 0]), np.array([0, 1, 0]), 0.5) == (2.0, 2, False)
    rep = Replay(64, 2, n_step=3, gamma=0.5)
    _episode(rep, [1.0, 2.0, 4.0, 8.0], terminated=True)            # slots 0..3 + final slot 4
    _episode(rep, [16.0, 32.0], terminated=False, start=10)         # truncated: slots 5, 6 + final 7
    b = rep.sample(200, np.random.default_rng(1))
    seen = {}
    for f, ret, disc, nf, nh in zip(b["frame"][:, 0, 0, 0], b["ret"], b["discount"], b["next_frame"][:, 0, 0, 0],
                                    b["next_h"][:, 0]):
        seen[int(f)] = (float(ret), float(disc), int(nf), float(nh))
    assert seen[0] == (1 + 0.5 * 2 + 0.25 * 4, 0.125, 3, 3.0)        # full 3 steps, bootstrap from obs 3
    assert seen[1] == (2 + 0.5 * 4 + 0.25 * 8, 0.0, 4, 4.0)          # reaches the terminal: no bootstrap
    assert seen[3] == (8.0, 0.0, 4, 4.0)
    assert seen[10] == (16 + 0.5 * 32, 0.25, 12, 12.0)               # truncation: bootstraps from the final obs
    assert seen[11] == (32.0, 0.5, 12, 12.0)
    assert set(seen) == {0, 1, 2, 3, 10, 11}                         # final observations are never a start


def test_replay_overwrite_and_incomplete_windows_are_never_sampled():
    rep = Replay(10, 1, n_step=3, gamma=0.9)
    for k in range(25):                                               # one long episode, wrapping twice
        rep.add(np.full((84, 84), k, np.uint8), np.ones(81), [k], 0, 1.0, False, False)
    b = rep.sample(300, np.random.default_rng(0))
    starts = set(b["frame"][:, 0, 0, 0].tolist())
    assert starts == set(range(15, 22))                               # 15..24 kept, the last 3 lack successors
    assert np.all(b["next_frame"][:, 0, 0, 0] == b["frame"][:, 0, 0, 0] + 3)
    assert np.allclose(b["discount"], 0.9 ** 3)


def test_prioritized_replay_prefers_high_td_and_weights():
    rep = Replay(64, 2, n_step=1, gamma=0.9, prioritized=True, alpha=1.0)
    _episode(rep, [0.0] * 20, terminated=True)
    slots = np.arange(20)
    td = np.where(slots == 5, 20.0, 1.0)        # P(5) ~ 0.5, uniform would be 0.05
    rep.update_priorities(slots, td)
    b = rep.sample(200, np.random.default_rng(0))
    is5 = b["frame"][:, 0, 0, 0] == 5
    assert 0.35 < np.mean(is5) < 0.7
    assert b["weights"].max() == pytest.approx(1.0)
    assert np.allclose(b["weights"][is5], b["weights"][is5][0])
    assert b["weights"][is5].max() < 0.5 * b["weights"][~is5].min()     # importance weights undo the bias


def test_update_reduces_td_loss_on_a_fixed_batch():
    torch.manual_seed(0)
    cfg = DQNConfig(lr=1e-3, n_step=1)
    agent = Agent(cfg, NetConfig("small", gru=False, dropout=0.0))
    rep = Replay(128, 1, n_step=1)
    _episode(rep, list(np.linspace(-1, 1, 40)), terminated=True)
    batch = rep.sample(32, np.random.default_rng(0))
    first = agent.update(batch)["loss"]
    for _ in range(30):
        last = agent.update(batch)["loss"]
    assert last < 0.5 * first and agent.updates == 31


def test_profiles():
    paper, budget = profile("paper"), profile("budget")
    assert (paper.learn_start, paper.capacity, paper.train_every, paper.batch, paper.lr, paper.gamma, paper.tau,
            paper.target_every) == (10_000, 50_000, 20, 64, 1e-4, 0.99, 0.01, 250)
    assert (budget.train_every, budget.lr, budget.learn_start, budget.capacity, budget.n_step, budget.dueling,
            budget.demos) == (4, 2.5e-4, 2_000, 100_000, 3, True, True)
    assert budget.total_steps <= 2_000_000 and set(PROFILES) == {"paper", "budget"}
    with pytest.raises(ValueError, match="unknown profile"):
        profile("nope")
    assert budget.epsilon(0) == budget.eps_start and budget.epsilon(10 ** 9) == budget.eps_end


def test_nature_checkpoint_fits_30_mb_and_round_trips(tmp_path):
    from export.trainer import pack_agent, unpack_agent
    torch.manual_seed(0)
    cfg = DQNConfig(n_step=1, tau=0.5)
    agent = Agent(cfg, NetConfig("nature"))
    rep = Replay(128, 256, n_step=1)
    _episode(rep, list(np.linspace(-1, 1, 30)), terminated=True)
    for _ in range(2):
        agent.update(rep.sample(8, np.random.default_rng(0)))
    packed = pack_agent(agent)
    assert packed["compact"] is True
    torch.save(packed, tmp_path / "ck.pt")
    assert (tmp_path / "ck.pt").stat().st_size < 30_000_000
    other = Agent(cfg, NetConfig("nature"))
    unpack_agent(other, torch.load(tmp_path / "ck.pt", weights_only=False))
    for (k, a), b in zip(agent.online.state_dict().items(), other.online.state_dict().values()):
        assert torch.equal(a, b), k
    for (k, a), b in zip(agent.target.state_dict().items(), other.target.state_dict().values()):
        diff = (agent.online.state_dict()[k] - a).abs().max()
        assert (a - b).abs().max() <= 1e-3 * diff + 1e-7, k
    sa, sb = agent.optimizer.state_dict()["state"], other.optimizer.state_dict()["state"]
    assert all(torch.equal(sa[i]["exp_avg_sq"], sb[i]["exp_avg_sq"]) for i in sa)
    assert all(torch.allclose(sa[i]["exp_avg"], sb[i]["exp_avg"], rtol=1e-3, atol=1e-7) for i in sa)
    small = pack_agent(Agent(cfg, NetConfig("small")))
    assert small["compact"] is False
