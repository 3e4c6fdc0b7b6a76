#!/usr/bin/env python3
"""PyTorch reference of the world-model bench (`cargo bench -p dropj-world-model --bench wm`):
the CPU timings of the original DROPJ implementation (ilkaza/DROPJ) that the bench prints beside
its own. Needs torch + numpy: `make bench-deps` installs them into `.venv-torch`, and the bench
runs this file with `.venv-torch/bin/python`.

Self-contained: the models below re-create the layer shapes, parameter names and
(where it matters for speed) the Python control flow of the reference code
(vae_model.py size='L'/ch='sesquialterate', dynamics_model.py MDNRNNDynamicsModel,
reward_model_pref.py RewardModelPref, mpc.py MPCAgent). It needs only torch + numpy,
so it can be re-run side by side with a Rust re-implementation.

Optionally, `--repo DIR` (a checkout of ilkaza/DROPJ) also imports the repository's
own classes (with stub modules for gym/matplotlib/PIL/IPython/tqdm, which the timed
paths do not use), copies the re-created weights into them, checks that both give
the same outputs, and times the repository's own methods as a cross-check.

Every number is the median wall time over --reps repetitions after --warmup
warm-up calls (time.perf_counter), with torch.set_num_threads(--threads).

Usage:
    .venv-torch/bin/python scripts/reference/torch_world_model.py --threads 2 --json run1.json
    .venv-torch/bin/python scripts/reference/torch_world_model.py --aggregate run1.json ...
"""

import argparse
import copy
import json
import os
import platform
import statistics
import sys
import time
import types

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.nn.utils import clip_grad_value_

NZ, RNN, NA, NMIX = 32, 256, 3, 5          # dropj.py: n_z_dim=32, rnn_size=256, 3 actions, 5 Gaussians
NOBS = NZ + 2 * RNN                         # env.n_obs_dim = 544, dream state [z, c, h]
ACT_LOW = np.array([-1.0, 0.0, 0.0])        # CarRacing action_space
ACT_HIGH = np.array([1.0, 1.0, 1.0])
KL_TOL = 0.5


# --------------------------------------------------------------------------- timing
# The host may be shared with other jobs. Repetitions are timed in blocks of >= --block-s
# seconds; for each block the CPU time used by *other* processes (from /proc/stat minus
# this process's own CPU time) is measured, and a block is kept only when others used
# <= --max-others cores. Blocks are collected until --reps clean repetitions exist or
# --max-wait seconds have passed (then the disturbed ones are used too and the result
# is flagged: clean_reps < reps). With --max-others >= 2 every block is kept.
CFG = {"max_others": 0.2, "block_s": 0.5, "max_wait": 900.0}


def _snap():
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:9]]
        busy = sum(v) - v[3] - v[4]
    except OSError:
        busy = 0
    return busy, time.process_time(), time.perf_counter()


def others_cores(s0, s1):
    hz = os.sysconf("SC_CLK_TCK")
    wall = s1[2] - s0[2]
    return max(0.0, (s1[0] - s0[0]) / hz - (s1[1] - s0[1])) / max(wall, 1e-9)


def bench(fn, reps, warmup):
    for _ in range(warmup):
        fn()
    clean, dirty, oc_clean = [], [], []
    t_start = time.perf_counter()
    while len(clean) < reps:
        block = []
        s0 = _snap()
        while not block or (time.perf_counter() - s0[2] < CFG["block_s"] and len(clean) + len(block) < reps):
            t0 = time.perf_counter()
            fn()
            block.append((time.perf_counter() - t0) * 1e3)
        oc = others_cores(s0, _snap())
        if oc <= CFG["max_others"]:
            clean += block
            oc_clean.append(oc)
        else:
            dirty += block
            if time.perf_counter() - t_start > CFG["max_wait"]:
                break
            time.sleep(0.5)   # leave the CPUs to whoever is using them, then try again
    ts = clean if len(clean) >= reps else clean + dirty
    ts = sorted(ts)
    return {"median_ms": statistics.median(ts), "min_ms": ts[0],
            "p90_ms": ts[min(len(ts) - 1, int(round(0.9 * (len(ts) - 1))))], "reps": len(ts),
            "clean_reps": len(clean), "discarded_reps": len(dirty),
            "others_cores": round(max(oc_clean), 3) if oc_clean else None,
            "elapsed_s": round(time.perf_counter() - t_start, 1)}


# --------------------------------------------------------------------------- VAE
class VAE84(nn.Module):
    """vae_model.VAEModel(size='L', ch='sesquialterate'): 84x84x3, conv 24-48-96-192-384."""

    def __init__(self, nz=NZ, ch1=24):
        super().__init__()
        self.top = 16 * ch1
        self.enc_conv1 = nn.Conv2d(3, ch1, 4, stride=2)             # 84 -> 41
        self.enc_conv2 = nn.Conv2d(ch1, 2 * ch1, 4, stride=2)       # 41 -> 19
        self.enc_conv3 = nn.Conv2d(2 * ch1, 4 * ch1, 4, stride=2)   # 19 -> 8
        self.enc_conv4 = nn.Conv2d(4 * ch1, 8 * ch1, 4, stride=1)   # 8 -> 5
        self.enc_conv5 = nn.Conv2d(8 * ch1, 16 * ch1, 4, stride=1)  # 5 -> 2
        self.fc_mu = nn.Linear(2 * 2 * 16 * ch1, nz)
        self.fc_log_var = nn.Linear(2 * 2 * 16 * ch1, nz)
        self.dec_fc = nn.Linear(nz, 2 * 2 * 16 * ch1)
        self.dec_deconv1 = nn.ConvTranspose2d(16 * ch1, 8 * ch1, 4, stride=1)  # 2 -> 5
        self.dec_deconv2 = nn.ConvTranspose2d(8 * ch1, 4 * ch1, 4, stride=1)   # 5 -> 8
        self.dec_deconv3 = nn.ConvTranspose2d(4 * ch1, 2 * ch1, 5, stride=2)   # 8 -> 19
        self.dec_deconv4 = nn.ConvTranspose2d(2 * ch1, ch1, 5, stride=2)       # 19 -> 41
        self.dec_deconv5 = nn.ConvTranspose2d(ch1, 3, 4, stride=2)             # 41 -> 84

    def encode(self, x):
        h = F.relu(self.enc_conv1(x))
        h = F.relu(self.enc_conv2(h))
        h = F.relu(self.enc_conv3(h))
        h = F.relu(self.enc_conv4(h))
        h = F.relu(self.enc_conv5(h))
        h = h.reshape(h.size(0), -1)
        return self.fc_mu(h), self.fc_log_var(h)

    def decode(self, z):
        h = self.dec_fc(z).reshape(z.size(0), self.top, 2, 2)
        h = F.relu(self.dec_deconv1(h))
        h = F.relu(self.dec_deconv2(h))
        h = F.relu(self.dec_deconv3(h))
        h = F.relu(self.dec_deconv4(h))
        return torch.clamp(torch.sigmoid(self.dec_deconv5(h)), min=1e-8, max=1 - 1e-8)

    def forward(self, x):
        mu, logvar = self.encode(x)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
        return self.decode(z), mu, logvar


class VAE64(nn.Module):
    """World-Models style VAE: 64x64x3, conv 32-64-128-256 (4x4 stride 2), latent 32."""

    def __init__(self, nz=NZ):
        super().__init__()
        self.enc_conv1 = nn.Conv2d(3, 32, 4, stride=2)      # 64 -> 31
        self.enc_conv2 = nn.Conv2d(32, 64, 4, stride=2)     # 31 -> 14
        self.enc_conv3 = nn.Conv2d(64, 128, 4, stride=2)    # 14 -> 6
        self.enc_conv4 = nn.Conv2d(128, 256, 4, stride=2)   # 6 -> 2
        self.fc_mu = nn.Linear(2 * 2 * 256, nz)
        self.fc_log_var = nn.Linear(2 * 2 * 256, nz)
        self.dec_fc = nn.Linear(nz, 1024)
        self.dec_deconv1 = nn.ConvTranspose2d(1024, 128, 5, stride=2)  # 1 -> 5
        self.dec_deconv2 = nn.ConvTranspose2d(128, 64, 5, stride=2)    # 5 -> 13
        self.dec_deconv3 = nn.ConvTranspose2d(64, 32, 6, stride=2)     # 13 -> 30
        self.dec_deconv4 = nn.ConvTranspose2d(32, 3, 6, stride=2)      # 30 -> 64

    def encode(self, x):
        h = F.relu(self.enc_conv1(x))
        h = F.relu(self.enc_conv2(h))
        h = F.relu(self.enc_conv3(h))
        h = F.relu(self.enc_conv4(h))
        h = h.reshape(h.size(0), -1)
        return self.fc_mu(h), self.fc_log_var(h)

    def decode(self, z):
        h = self.dec_fc(z).reshape(z.size(0), 1024, 1, 1)
        h = F.relu(self.dec_deconv1(h))
        h = F.relu(self.dec_deconv2(h))
        h = F.relu(self.dec_deconv3(h))
        return torch.clamp(torch.sigmoid(self.dec_deconv4(h)), min=1e-8, max=1 - 1e-8)

    forward = VAE84.forward


def vae_train_loss(recon, x, mu, logvar):
    """vae_model.loss_function in training mode: per-image summed MSE + KL clamped at kl_tolerance*nz."""
    mse = torch.mean(torch.sum((recon - x) ** 2, dim=[1, 2, 3]))
    kld = -0.5 * torch.sum(1 + logvar - mu.pow(2) - logvar.exp(), dim=1)
    kld = torch.max(kld, torch.tensor(KL_TOL * NZ))
    return mse + torch.mean(kld)


def squash_and_permute(batch_nhwc):
    """VAEModel.format_batch / encode_frame: scale to [0,1] if needed, NHWC -> NCHW."""
    obs_norm = 255.0 if batch_nhwc.max() > 1.0 else 1.0
    return (batch_nhwc / obs_norm).permute(0, 3, 1, 2)


# --------------------------------------------------------------------------- MDN-RNN
class MDNRNN(nn.Module):
    """dynamics_model.MDNRNNDynamicsModel: LSTMCell(35 -> 256) + Linear(256 -> 32*5*3)."""

    def __init__(self):
        super().__init__()
        self.lstm_cell = nn.LSTMCell(input_size=NZ + NA, hidden_size=RNN)
        self.output_w = nn.Linear(RNN, NZ * NMIX * 3)


def run_lstmcell_repo(cell, input_x, seq_lens, initial_state):
    """Same ops as MDNRNNDynamicsModel.run_lstmcell (sort, per-step active-batch count,
    cat, clone, unsort) so the Python/dispatch overhead is reproduced."""
    batch_size, max_seq_len, _ = input_x.size()
    seq_lens, sort_indices = seq_lens.sort(descending=True)
    input_x = input_x[sort_indices]
    if initial_state is None:
        h = torch.zeros(batch_size, RNN)
        c = torch.zeros(batch_size, RNN)
    else:
        c, h = initial_state
        if h.shape[0] > 1:
            h = h[sort_indices, :]
            c = c[sort_indices, :]
    outputs, c_states = [], []
    for t in range(max_seq_len):
        active = sum([l > t for l in seq_lens]) if seq_lens.shape[0] > 1 else 1
        h_u, c_u = cell(input_x[:active, t, :], (h[:active], c[:active]))
        h = torch.cat((h_u, h[active:]), dim=0)
        c = torch.cat((c_u, c[active:]), dim=0)
        outputs.append(h.unsqueeze(1).clone())
        c_states.append(c.unsqueeze(1).clone())
    outputs = torch.cat(outputs, dim=1)
    c_states = torch.cat(c_states, dim=1)
    _, unsort = sort_indices.sort()
    outputs = outputs[unsort]
    c_states = c_states[unsort]
    return outputs, c_states, outputs[:, -1, :], c_states[:, -1, :]


def mdn_forward_repo(m, input_x, seq_lens, initial_state=None):
    """MDNRNNDynamicsModel.forward. Output layout: the 480 outputs are 32 groups of 15
    = [logmix(5), mean(5), logstd(5)] per latent dimension."""
    outputs, c_states, h_n, c_n = run_lstmcell_repo(m.lstm_cell, input_x, seq_lens - 1, initial_state)
    h_states = outputs
    outputs = m.output_w(outputs.reshape(-1, RNN)).reshape(-1, NMIX * 3)
    logmix, mean, logstd = torch.split(outputs, NMIX, dim=1)
    logmix = logmix - torch.logsumexp(logmix, dim=1, keepdim=True)
    return c_states, h_states, (c_n, h_n), logmix, mean, logstd


def mdn_loss_repo(logmix, mean, logstd, y):
    n, T, _ = y.shape
    shape = [n, T, NZ, NMIX]
    mean, logmix, logstd = mean.reshape(shape), logmix.reshape(shape), logstd.reshape(shape)
    y = torch.unsqueeze(y, 3)
    lsq = torch.log(torch.sqrt(torch.tensor(2.0 * np.pi)))
    v = logmix + (-0.5 * ((y - mean) / torch.exp(logstd)) ** 2 - logstd - lsq)
    v = torch.logsumexp(v, dim=3)
    return -torch.mean(torch.mean(torch.mean(v, dim=2), dim=1))


def mdn_format_batch(obses, logvars, actions, traj_lens):
    """MDNRNNDynamicsModel.format_batch: sample z, shift inputs/targets by one step."""
    z = obses + torch.exp(logvars / 2) * torch.randn_like(logvars)
    inputs = torch.cat((z[:, :-1, :], actions[:, :-1, :]), dim=2)
    return inputs, z[:, 1:, :], traj_lens - 1


class MDNRNNFast(nn.Module):
    """Same maths, idiomatic torch: fused nn.LSTM over the whole sequence (training only;
    it does not expose c at every step, which the repo needs for [z,c,h] states)."""

    def __init__(self):
        super().__init__()
        self.lstm = nn.LSTM(NZ + NA, RNN, batch_first=True)
        self.output_w = nn.Linear(RNN, NZ * NMIX * 3)

    def loss(self, inputs, targets):
        out, _ = self.lstm(inputs)
        B, T, _ = out.shape
        p = self.output_w(out).reshape(B, T, NZ, 3 * NMIX)
        logmix, mean, logstd = p.split(NMIX, dim=-1)
        logmix = logmix - torch.logsumexp(logmix, dim=-1, keepdim=True)
        y = targets.unsqueeze(-1)
        lp = -0.5 * ((y - mean) * torch.exp(-logstd)) ** 2 - logstd - 0.5 * np.log(2 * np.pi)
        return -torch.logsumexp(logmix + lp, dim=-1).mean()


# --------------------------------------------------------------------------- reward ensemble
def gen_net(in_size, H=256, n_layers=3):
    """reward_model_pref.gen_net(activation='tanh'): 3x (Linear 256 + LeakyReLU) + Linear(1) + Tanh."""
    layers = []
    for _ in range(n_layers):
        layers += [nn.Linear(in_size, H), nn.LeakyReLU()]
        in_size = H
    layers += [nn.Linear(in_size, 1), nn.Tanh()]
    return nn.Sequential(*layers)


def soft_xent(logits, target):
    return -(target * F.log_softmax(logits, dim=1)).sum() / logits.shape[0]


def reward_step_repo(ensemble, opt, seg1, seg2, labels_np, perms, batch=128):
    """One mini-batch of RewardModelPref.train_soft_reward_gui (use_justifications=True):
    per member numpy gather, two forwards, 3 equivalent losses + assert, one Adam step."""
    opt.zero_grad()
    loss = torch.tensor(0.0)
    ens_loss = np.zeros(len(ensemble))
    for member, net in enumerate(ensemble):
        idxs = perms[member][:batch]
        s1, s2 = seg1[idxs], seg2[idxs]
        labels = torch.from_numpy(labels_np[idxs].flatten())
        r1 = net(torch.from_numpy(s1).float()).sum(axis=1)
        r2 = net(torch.from_numpy(s2).float()).sum(axis=1)
        r_hat = torch.cat([r1, r2], dim=-1)
        target = torch.zeros_like(r_hat)
        target[:, 0] = labels
        target[:, 1] = 1 - labels
        curr = soft_xent(r_hat, target)
        curr_a = nn.BCEWithLogitsLoss()(r_hat[:, 0] - r_hat[:, 1], labels.float())
        probs = torch.softmax(r_hat, dim=1)
        _curr_b = nn.BCELoss()(probs[:, 0], labels.float())
        assert abs(curr.item() - curr_a.item()) <= 1e-3
        loss = loss + curr
        ens_loss[member] += curr.item() * len(r_hat)
    loss.backward()
    opt.step()
    return ens_loss


def reward_step_lean(ensemble, opt, x1, x2, labels):
    """Same objective, minimal ops: one forward per member on [seg1; seg2]."""
    opt.zero_grad()
    B = x1.shape[0]
    x = torch.cat((x1, x2), 0)
    target = torch.stack((labels, 1 - labels), 1)
    loss = 0.0
    for net in ensemble:
        r = net(x).sum(1).view(2, B).t()
        loss = loss + soft_xent(r, target)
    loss.backward()
    opt.step()
    return loss.item()


# --------------------------------------------------------------------------- MPC
def make_act_seqs(plan_horizon=15, obst=None):
    """MPCAgent.set_action_sequences(use_random=False): 6 constant + 9 two-stage = 15 sequences."""
    steer, acc = 1.0, 0.2
    brake = 0.05 if obst == '_chuckccarobst' else (0.1 if obst == '_chuckcobst' else 0.2)
    predefined = np.array([[0.0, acc, 0.0], [-steer, 0.1, 0.0], [steer, 0.1, 0.0],
                           [0.0, 0.1, 0.0], [-steer, acc, 0.0], [steer, acc, 0.0]])
    seqs = [np.tile(a, (plan_horizon, 1)) for a in predefined]
    actions = [[0.0, 0.1, 0.0], [0.0, acc, 0.0], [-steer, 0.1, 0.0], [steer, 0.1, 0.0],
               [steer, acc, 0.0], [-steer, acc, 0.0], [-steer, 0.1, brake], [steer, 0.1, brake],
               [0.0, 0.1, brake]]
    weights = [0.13, 0.32, 0.30, 0.20, 0.01, 0.01, 0.01, 0.01, 0.01]
    for a1 in actions:
        full = np.zeros((plan_horizon, 3))
        n1 = np.random.randint(1, plan_horizon)
        full[:n1] = a1
        full[n1:] = actions[np.random.choice(len(actions), p=weights)]
        seqs.append(full)
    return seqs


def next_obs_mean_repo(m, obs, act, init_state, temperature=0.1):
    """MDNRNNDynamicsModel.next_obs_gpu(sample=False): mixture mean with sharpened weights."""
    obs, act = obs.unsqueeze(1), act.unsqueeze(1)
    input_x = torch.cat([obs, act], dim=-1)
    seq_lens = torch.tensor(input_x.shape[1] + 1, dtype=torch.float).unsqueeze(0)
    _, _, last_state, logmix, mean, _ = mdn_forward_repo(m, input_x, seq_lens, initial_state=init_state)
    shape = [obs.shape[0], 1, NZ, NMIX]
    mean = torch.reshape(mean, shape)
    lm = torch.reshape(logmix / temperature, shape)
    lm = lm - torch.logsumexp(lm, dim=3, keepdim=True)
    mixed = torch.sum(torch.exp(lm) * mean, dim=3)
    return mixed[:, -1, :], (last_state[0], last_state[1])


def enc_traj_of_act_seq_repo(m, init_obs, act_seq, traj_len, init_state):
    """MDNRNNDynamicsModel.enc_traj_of_act_seq for one sequence (batch 1)."""
    obs = torch.tensor(init_obs, dtype=torch.float)
    act_seq = torch.tensor(act_seq, dtype=torch.float)
    ch = (torch.tensor(init_state[0], dtype=torch.float), torch.tensor(init_state[1], dtype=torch.float))
    traj = [torch.cat((obs, ch[0], ch[1]), dim=1)]
    for t in range(traj_len - 1):
        obs, ch = next_obs_mean_repo(m, obs, act_seq[:, t, :], ch, temperature=0.1)
        traj.append(torch.cat((obs, ch[0], ch[1]), dim=1))
    return torch.stack(traj).squeeze(1).cpu().numpy()


def traj_return_repo(ensemble, traj, act_seq):
    """MPCAgent.get_enc_traj_return (preference model): scale actions, r_hat mean over 3 members."""
    acts = np.stack([np.clip(2 * (a - ACT_LOW) / (ACT_HIGH - ACT_LOW) - 1, -1, 1) for a in act_seq])
    x = np.concatenate((traj[:-1], acts), axis=1)
    r_hats = np.array([net(torch.from_numpy(x).float()).detach().cpu().numpy() for net in ensemble])
    rews = np.squeeze(np.mean(r_hats, axis=0))
    return np.sum((1.0 ** np.arange(len(act_seq))) * rews)


def mpc_replan_repo(m, ensemble, init_obs, plan_horizon=15, timers=None):
    """MPCAgent.__call__ replan: new action sequences, then roll and score them one by one."""
    act_seqs = make_act_seqs(plan_horizon)
    best, rets = None, []
    t_roll = t_rew = 0.0
    for act_seq in act_seqs:
        t0 = time.perf_counter()
        traj = enc_traj_of_act_seq_repo(m, init_obs[:NZ][None], act_seq[None], plan_horizon + 1,
                                        (init_obs[NZ:NZ + RNN][None], init_obs[-RNN:][None]))
        t1 = time.perf_counter()
        ret = traj_return_repo(ensemble, traj, act_seq)
        t2 = time.perf_counter()
        t_roll += t1 - t0
        t_rew += t2 - t1
        rets.append(ret)
        if best is None or ret > best[0]:
            best = (ret, act_seq)
    if timers is not None:
        timers["roll"].append(t_roll * 1e3)
        timers["rew"].append(t_rew * 1e3)
    return best, rets, act_seqs


_LOW_T = torch.tensor(ACT_LOW, dtype=torch.float)
_HIGH_T = torch.tensor(ACT_HIGH, dtype=torch.float)


def mpc_replan_batched(m, ensemble, init_obs, act_seqs, plan_horizon=15, temperature=0.1):
    """All S sequences advanced together (batch S); ensemble scores all S*H states at once."""
    A = torch.from_numpy(np.stack(act_seqs)).float()            # [S, H, 3]
    S = A.shape[0]
    x0 = torch.from_numpy(init_obs).float()
    z = x0[:NZ].expand(S, NZ)
    c = x0[NZ:NZ + RNN].expand(S, RNN).contiguous()
    h = x0[NZ + RNN:].expand(S, RNN).contiguous()
    states = [torch.cat((z, c, h), 1)]
    for t in range(plan_horizon):
        h, c = m.lstm_cell(torch.cat((z, A[:, t]), 1), (h, c))
        lm, mu, _ = m.output_w(h).view(S, NZ, 3 * NMIX).split(NMIX, -1)
        z = (torch.softmax(lm / temperature, -1) * mu).sum(-1)   # == repo's normalise-then-sharpen
        states.append(torch.cat((z, c, h), 1))
    traj = torch.stack(states, 1)                                # [S, H+1, 544]
    acts = (2 * (A - _LOW_T) / (_HIGH_T - _LOW_T) - 1).clamp(-1, 1)
    x = torch.cat((traj[:, :-1], acts), -1).reshape(S * plan_horizon, NOBS + NA)
    r = torch.stack([net(x) for net in ensemble]).mean(0).view(S, plan_horizon)
    rets = r.sum(1)
    return int(rets.argmax()), rets


def get_pi_idx(x, pdf):
    acc = 0
    for i in range(pdf.shape[0]):
        acc += pdf[i]
        if acc >= x:
            return i
    return -1


def next_obs_sample_repo(m, obs_np, act_np, init_state_np, temperature):
    """MDNRNNDynamicsModel.next_obs(sample=True): used every real env step in deployment
    (temperature 0.1) and every dream step (DreamEnv.step, temperature 1.0)."""
    obs = torch.tensor(obs_np, dtype=torch.float)
    act = torch.tensor(act_np, dtype=torch.float)
    init_state = (torch.tensor(init_state_np[0], dtype=torch.float),
                  torch.tensor(init_state_np[1], dtype=torch.float))
    input_x = torch.cat([obs.unsqueeze(1), act.unsqueeze(1)], dim=-1)
    seq_lens = torch.tensor(input_x.shape[1] + 1, dtype=torch.float).unsqueeze(0)
    _, _, last_state, logmix, mean, logstd = mdn_forward_repo(m, input_x, seq_lens, initial_state=init_state)
    lm2 = logmix / temperature
    lm2 -= lm2.max()
    lm2 = torch.exp(lm2)
    lm2 /= lm2.sum(axis=1).reshape(NZ, 1)
    mixture_idx, chosen_mean, chosen_logstd = torch.zeros(NZ), torch.zeros(NZ), torch.zeros(NZ)
    for j in range(NZ):
        idx = get_pi_idx(torch.rand(1), lm2[j])
        mixture_idx[j] = idx
        chosen_mean[j] = mean[j][idx]
        chosen_logstd[j] = logstd[j][idx]
    rg = torch.randn(NZ) * torch.sqrt(torch.tensor(temperature))
    next_z = (chosen_mean + torch.exp(chosen_logstd) * rg).reshape(1, NZ).cpu().numpy()
    st = (last_state[0].cpu().numpy(), last_state[1].cpu().numpy())
    return np.concatenate((next_z, st[0], st[1]), axis=1), st


def encode_frame_repo(vae, obs_u8):
    """EncoderModel.encode_frame: HxWx3 uint8 numpy -> latent mean (numpy)."""
    x = torch.tensor(obs_u8, dtype=torch.float).unsqueeze(0)
    mu, _ = vae.encode(squash_and_permute(x))
    return mu[0, :].cpu().numpy()


def decode_latent_repo(vae, z_np):
    """EncoderModel.decode_latent: latent (numpy) -> HxWx3 float frame in [0,1]."""
    z = torch.tensor(z_np, dtype=torch.float).unsqueeze(0)
    return vae.decode(z)[0].cpu().numpy().transpose(1, 2, 0)


# --------------------------------------------------------------------------- repo import (optional)
def import_repo(repo_dir):
    """Import the reference classes; stub modules the timed code paths never use."""
    import importlib

    def stub(name):
        mod = types.ModuleType(name)

        class _Dummy:
            def __init__(self, *a, **k):
                pass

            def __call__(self, *a, **k):
                return _Dummy()

            def __getattr__(self, item):
                return _Dummy()

        mod.__getattr__ = lambda item: _Dummy
        mod.__path__ = []
        return mod

    for name in ["gym", "gym.spaces", "gym.spaces.box", "gym.utils", "matplotlib", "matplotlib.pyplot",
                 "matplotlib.animation", "PIL", "PIL.Image", "IPython", "IPython.display", "tqdm"]:
        try:
            importlib.import_module(name)
        except Exception:
            sys.modules[name] = stub(name)
    sys.path.insert(0, repo_dir)
    import vae_model, dynamics_model, reward_model_pref, mpc, utils  # noqa: E401
    reward_model_pref.device = "cpu"   # module hard-codes device = 'cuda'
    return vae_model, dynamics_model, reward_model_pref, mpc, utils


# --------------------------------------------------------------------------- aggregate
def aggregate(paths):
    """Print a markdown table: per benchmark, median over runs of the per-run medians,
    and the range (min..max) of the per-run medians."""
    runs = [json.load(open(p)) for p in paths]
    print(f"runs: {len(runs)}; threads: {sorted({r['env']['num_threads'] for r in runs})}; "
          f"torch {runs[0]['env']['torch']}")
    print("| key | what | median of run medians (ms) | range of run medians (ms) | throughput |")
    print("|---|---|---:|---:|---:|")
    for section in ("results", "repo_results"):
        keys = [k for k in runs[0].get("order", []) if section == "results"] or \
            [k for k, v in runs[0].get(section, {}).items() if isinstance(v, dict)]
        for k in keys:
            meds = [r[section][k]["median_ms"] for r in runs if k in r.get(section, {})]
            if not meds:
                continue
            m = statistics.median(meds)
            r0 = runs[0][section][k]
            tp = ""
            if "throughput_unit" in r0:
                per = r0["throughput"] * r0["median_ms"] / 1e3
                tp = f"{per * 1e3 / m:.0f} {r0['throughput_unit']}"
            name = k if section == "results" else "REPO " + k
            print(f"| {name} | {r0['desc']} | {m:.2f} | {min(meds):.2f}..{max(meds):.2f} | {tp} |")
    for k in ("rollout_part_median_ms", "scoring_part_median_ms"):
        vals = [r["results"]["mpc_replan_repo"][k] for r in runs if "mpc_replan_repo" in r["results"]]
        if vals:
            print(f"| mpc_replan_repo.{k} | part of the one-by-one replan | {statistics.median(vals):.2f} | "
                  f"{min(vals):.2f}..{max(vals):.2f} | |")
    for k in runs[0].get("derived", {}):
        vals = [r["derived"][k] for r in runs if k in r.get("derived", {})]
        print(f"| derived.{k} | | {statistics.median(vals):.2f} | {min(vals):.2f}..{max(vals):.2f} | |")


# --------------------------------------------------------------------------- main
def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--long-reps", type=int, default=20, help="reps for the seq-999 MDN step")
    ap.add_argument("--skip-long", action="store_true", help="skip MDN training at the repo's seq len 999")
    ap.add_argument("--skip-anomaly", action="store_true")
    ap.add_argument("--repo", default=None, help="path to a checkout of ilkaza/DROPJ (optional cross-check)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--max-others", type=float, default=0.2,
                    help="a block of reps is kept only if other processes used <= this many cores")
    ap.add_argument("--block-s", type=float, default=0.5, help="minimum length of a timed block of reps")
    ap.add_argument("--max-wait", type=float, default=900.0,
                    help="per benchmark, give up waiting for clean blocks after this many seconds")
    ap.add_argument("--aggregate", nargs="+", default=None, metavar="JSON",
                    help="only print a markdown table over earlier --json outputs, then exit")
    args = ap.parse_args()
    if args.aggregate:
        aggregate(args.aggregate)
        return
    CFG.update(max_others=args.max_others, block_s=args.block_s, max_wait=args.max_wait)

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    np.random.seed(0)
    R, W = args.reps, args.warmup
    results = {}
    order = []

    def rec(key, desc, res, per=None, unit=None):
        res = dict(res)
        res["desc"] = desc
        if per:
            res["throughput"] = per * 1e3 / res["median_ms"]
            res["throughput_unit"] = unit
        results[key] = res
        order.append(key)
        tp = f"  {res['throughput']:.0f} {unit}" if per else ""
        print(f"{key:34s} median {res['median_ms']:9.3f} ms  (min {res['min_ms']:.3f}, p90 {res['p90_ms']:.3f})"
              f"{tp}  [clean {res['clean_reps']}/{res['reps']}, discarded {res['discarded_reps']}, {res['elapsed_s']} s]",
              flush=True)

    env_info = {
        "python": sys.version.split()[0], "platform": platform.platform(), "torch": torch.__version__,
        "numpy": np.__version__, "num_threads": torch.get_num_threads(),
        "num_interop_threads": torch.get_num_interop_threads(),
        "mkldnn_available": torch.backends.mkldnn.is_available(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(), "os_cpu_count": os.cpu_count(),
        "loadavg_at_start": open("/proc/loadavg").read().split()[:3],
    }
    print(json.dumps(env_info, indent=1), flush=True)

    # ---------------- (a) VAE training steps
    def vae_step_fn(model, opt, x_nhwc):
        def step():
            opt.zero_grad()
            x = squash_and_permute(x_nhwc)
            recon, mu, logvar = model(x)
            loss = vae_train_loss(recon, x, mu, logvar)
            loss.backward()
            opt.step()
            return loss.item()
        return step

    vae84 = VAE84()
    opt84 = torch.optim.Adam(vae84.parameters(), lr=1e-3)
    x84 = torch.randint(0, 256, (32, 84, 84, 3)).float()   # DataLoader gives float tensors of 0..255
    rec("vae84_train_b32", "VAE 84x84 (24-48-96-192-384) fwd+bwd+Adam, batch 32",
        bench(vae_step_fn(vae84, opt84, x84), R, W), per=32, unit="img/s")
    if not args.skip_anomaly:
        torch.autograd.set_detect_anomaly(True)   # dropj.py turns this on globally
        rec("vae84_train_b32_anomaly", "same, with torch.autograd.set_detect_anomaly(True) as in dropj.py",
            bench(vae_step_fn(vae84, opt84, x84), max(10, R // 3), 2), per=32, unit="img/s")
        torch.autograd.set_detect_anomaly(False)

    vae64 = VAE64()
    opt64 = torch.optim.Adam(vae64.parameters(), lr=1e-3)
    x64 = torch.randint(0, 256, (32, 64, 64, 3)).float()
    rec("vae64_train_b32", "VAE 64x64 (32-64-128-256, k4 s2) fwd+bwd+Adam, batch 32",
        bench(vae_step_fn(vae64, opt64, x64), R, W), per=32, unit="img/s")

    # ---------------- (b) MDN-RNN training steps
    mdn = MDNRNN()
    opt_mdn = torch.optim.Adam(mdn.parameters(), lr=1e-3)

    def mdn_data(B, T):
        # repo batch: obses/logvars [B, T+1, 32], actions [B, T+1, 3], traj_lens = T+2 (len(rollout)+1)
        return (torch.randn(B, T + 1, NZ), torch.full((B, T + 1, NZ), -3.0) + 0.1 * torch.randn(B, T + 1, NZ),
                torch.rand(B, T + 1, NA) * torch.tensor([2.0, 1.0, 1.0]) - torch.tensor([1.0, 0.0, 0.0]),
                torch.full((B,), float(T + 2)))

    def mdn_step_fn(batch):
        def step():
            opt_mdn.zero_grad()
            inputs, targets, lens = mdn_format_batch(*batch)
            _, _, _, lm, mu, ls = mdn_forward_repo(mdn, inputs, lens)
            loss = mdn_loss_repo(lm, mu, ls, targets)
            loss.backward()
            clip_grad_value_(mdn.parameters(), 1.0)
            opt_mdn.step()
            return loss.item()
        return step

    fast = MDNRNNFast()
    opt_fast = torch.optim.Adam(fast.parameters(), lr=1e-3)

    def fast_step_fn(batch):
        def step():
            opt_fast.zero_grad()
            inputs, targets, _ = mdn_format_batch(*batch)
            loss = fast.loss(inputs, targets)
            loss.backward()
            clip_grad_value_(fast.parameters(), 1.0)
            opt_fast.step()
            return loss.item()
        return step

    b32 = mdn_data(32, 32)
    rec("mdn_train_b32_T32_repo", "MDN-RNN fwd+bwd+clip+Adam, B32 T32, repo LSTMCell loop",
        bench(mdn_step_fn(b32), R, W), per=32 * 32, unit="steps/s")
    if not args.skip_anomaly:
        torch.autograd.set_detect_anomaly(True)
        rec("mdn_train_b32_T32_repo_anomaly", "same, with set_detect_anomaly(True) as in dropj.py",
            bench(mdn_step_fn(b32), max(10, R // 3), 2), per=32 * 32, unit="steps/s")
        torch.autograd.set_detect_anomaly(False)
    rec("mdn_train_b32_T32_fused", "MDN-RNN same maths, fused nn.LSTM, B32 T32",
        bench(fast_step_fn(b32), R, W), per=32 * 32, unit="steps/s")
    if not args.skip_long:
        b999 = mdn_data(32, 999)
        rec("mdn_train_b32_T999_repo", "MDN-RNN B32 T999 (repo: episodes padded to 1000), LSTMCell loop",
            bench(mdn_step_fn(b999), args.long_reps, 2), per=32 * 999, unit="steps/s")
        rec("mdn_train_b32_T999_fused", "MDN-RNN B32 T999, fused nn.LSTM",
            bench(fast_step_fn(b999), args.long_reps, 2), per=32 * 999, unit="steps/s")
        del b999

    # ---------------- (c) reward ensemble training steps
    def reward_setup(in_dim, n=128, seg=20):
        ens = [gen_net(in_dim) for _ in range(3)]
        opt = torch.optim.Adam([p for n_ in ens for p in n_.parameters()], lr=3e-4)
        s1 = np.random.randn(n, seg, in_dim).astype(np.float32)
        s2 = np.random.randn(n, seg, in_dim).astype(np.float32)
        lab = np.random.choice([0.0, 0.25, 0.5, 0.75, 1.0], size=(n, 1)).astype(np.float32)
        return ens, opt, s1, s2, lab

    for in_dim, tag in [(NOBS + NA, "547"), (RNN + NZ + NA, "291")]:
        ens, opt, s1, s2, lab = reward_setup(in_dim)
        what = "[z,c,h,a]=547 (repo)" if tag == "547" else "[h,z,a]=291 (variant)"

        def rstep(ens=ens, opt=opt, s1=s1, s2=s2, lab=lab):
            perms = [np.random.permutation(s1.shape[0]) for _ in range(3)]
            return reward_step_repo(ens, opt, s1, s2, lab, perms)
        rec(f"reward_train_b128_in{tag}_repo", f"reward ensemble step, 128 pairs x 20, in {what}, repo ops",
            bench(rstep, R, W), per=128, unit="pairs/s")
        t1, t2, tl = torch.from_numpy(s1), torch.from_numpy(s2), torch.from_numpy(lab.flatten())
        rec(f"reward_train_b128_in{tag}_lean", f"same objective, one fwd per member, in {what}",
            bench(lambda: reward_step_lean(ens, opt, t1, t2, tl), R, W), per=128, unit="pairs/s")

    # ---------------- (d) MPC replan + (d/e) single-frame encode/decode
    ens547 = [gen_net(NOBS + NA) for _ in range(3)]
    vae84.eval()
    frame = np.random.randint(0, 256, (84, 84, 3), dtype=np.uint8)
    init_obs = np.concatenate((np.random.randn(NZ) * 0.5, np.tanh(np.random.randn(2 * RNN))))  # [z, c, h] float64
    with torch.no_grad():
        # correctness: batched == one-by-one on the same sequences
        np.random.seed(1)
        (_, _), rets_seq, seqs = mpc_replan_repo(mdn, ens547, init_obs)
        bi, rets_b = mpc_replan_batched(mdn, ens547, init_obs, seqs)
        assert np.allclose(np.array(rets_seq), rets_b.numpy(), atol=1e-4), (rets_seq, rets_b)
        assert bi == int(np.argmax(rets_seq))
        timers = {"roll": [], "rew": []}
        rec("mpc_replan_repo", "MPC replan, 15 seqs x H15, one seq at a time (mpc.py), incl. scoring",
            bench(lambda: mpc_replan_repo(mdn, ens547, init_obs, timers=timers), R, W))
        results["mpc_replan_repo"]["rollout_part_median_ms"] = statistics.median(timers["roll"])
        results["mpc_replan_repo"]["scoring_part_median_ms"] = statistics.median(timers["rew"])
        print(f"{'':34s} of which rollout {statistics.median(timers['roll']):.3f} ms, "
              f"ensemble scoring {statistics.median(timers['rew']):.3f} ms")
        rec("mpc_replan_batched", "MPC replan, all 15 seqs batched, ensemble on 225 states at once",
            bench(lambda: mpc_replan_batched(mdn, ens547, init_obs, make_act_seqs(15)), R, W))
        cs = (init_obs[NZ:NZ + RNN][None], init_obs[-RNN:][None])
        act = np.array([[0.0, 0.2, 0.0]])
        rec("rnn_next_obs_sample_repo", "MDN next_obs(sample=True), batch 1 (every env/dream step)",
            bench(lambda: next_obs_sample_repo(mdn, init_obs[:NZ][None], act, cs, 0.1), R, W))
        rec("vae84_encode_frame", "VAE encode_frame, one 84x84 uint8 frame -> z (no_grad)",
            bench(lambda: encode_frame_repo(vae84, frame), R, W))
        z = init_obs[:NZ]
        rec("vae84_decode_latent", "VAE decode_latent, one z -> 84x84x3 frame (no_grad)",
            bench(lambda: decode_latent_repo(vae84, z), R, W))
        vae64.eval()
        rec("vae64_decode_latent", "64x64 VAE decode, one z -> 64x64x3 frame (no_grad)",
            bench(lambda: vae64.decode(torch.from_numpy(z).float()[None])[0].numpy().transpose(1, 2, 0), R, W))

        def dream_step():
            nxt, _ = next_obs_sample_repo(mdn, init_obs[:NZ][None], act, cs, 1.0)
            return decode_latent_repo(vae84, nxt[0, :NZ])
        rec("dream_step_repo", "dream play step: next_obs(sample, T=1.0) + decode_latent (no plt)",
            bench(dream_step, R, W))

    derived = {
        "deploy_ms_per_env_step": results["vae84_encode_frame"]["median_ms"]
        + results["rnn_next_obs_sample_repo"]["median_ms"] + results["mpc_replan_repo"]["median_ms"] / 4,
        "vae84_epoch_s_540k_frames": results["vae84_train_b32"]["median_ms"] * 540000 / 32 / 1e3,
    }
    if "mdn_train_b32_T999_repo" in results:
        derived["mdn_epoch_s_17_batches"] = results["mdn_train_b32_T999_repo"]["median_ms"] * 17 / 1e3
    print("derived:", json.dumps(derived, indent=1))

    # ---------------- optional cross-check with the repository's own classes
    repo_results = {}
    if args.repo:
        vae_model, dynamics_model, reward_model_pref, mpc, utils = import_repo(args.repo)
        fenv = types.SimpleNamespace(n_z_dim=NZ, rnn_size=RNN, n_act_dim=NA, n_obs_dim=NOBS,
                                     action_space=types.SimpleNamespace(low=ACT_LOW, high=ACT_HIGH))
        rvae = vae_model.VAEModel(fenv, kl_tolerance=KL_TOL, size='L', ch='sesquialterate')
        rvae.load_state_dict(vae84.state_dict())
        rdyn = dynamics_model.MDNRNNDynamicsModel(fenv, grad_clip=1.0)
        rdyn.load_state_dict(mdn.state_dict())
        rrew = reward_model_pref.RewardModelPref(NOBS, NA, ensemble_size=3, size_segment=20, activation='tanh',
                                                 lr=3e-4, train_batch_size=128, capacity=128)
        for i in range(3):
            rrew.ensemble[i].load_state_dict(ens547[i].state_dict())
        n_par = lambda mm: sum(p.numel() for p in mm.parameters())
        assert n_par(rvae) == n_par(vae84) and n_par(rdyn) == n_par(mdn)
        assert all(n_par(a) == n_par(b) for a, b in zip(rrew.ensemble, ens547))

        def rrec(key, desc, res):
            res = dict(res)
            res["desc"] = desc
            repo_results[key] = res
            print(f"REPO {key:29s} median {res['median_ms']:9.3f} ms  (min {res['min_ms']:.3f}, "
                  f"p90 {res['p90_ms']:.3f})  [clean {res['clean_reps']}/{res['reps']}, "
                  f"discarded {res['discarded_reps']}]", flush=True)

        with torch.no_grad():
            rvae.eval()
            assert np.allclose(rvae.encode_frame(frame), encode_frame_repo(vae84, frame), atol=1e-5)
            assert np.allclose(rvae.decode_latent(init_obs[:NZ]), decode_latent_repo(vae84, init_obs[:NZ]),
                               atol=1e-6)
            agent = mpc.MPCAgent(fenv, None, rrew, rdyn, plan_horizon=15, n_blind_steps=4, use_random=False)
            np.random.seed(1)
            agent.set_action_sequences()
            best = agent.run(init_obs)
            assert abs(best['traj_ret'] - max(rets_seq)) < 1e-4, (best['traj_ret'], max(rets_seq))
            # what the repo's code does if the 15 sequences are passed as one batch
            try:
                seq_arr = np.stack(agent.act_seqs)
                tr = rdyn.enc_traj_of_act_seq(np.repeat(init_obs[None, :NZ], 15, 0), seq_arr, 16,
                                              (np.repeat(init_obs[None, NZ:NZ + RNN], 15, 0),
                                               np.repeat(init_obs[None, -RNN:], 15, 0)))
                repo_results["batched_call_result_shape"] = list(tr.shape)
            except Exception as e:  # noqa: BLE001
                repo_results["batched_call_error"] = f"{type(e).__name__}: {e}"
            print("REPO batched enc_traj_of_act_seq:", repo_results.get("batched_call_result_shape",
                                                                       repo_results.get("batched_call_error")))

            def r_replan():
                agent.set_action_sequences()
                return agent.run(init_obs)
            rrec("mpc_replan_repo", "MPCAgent.set_action_sequences + run (repo code)", bench(r_replan, R, W))
            rrec("vae84_encode_frame", "EncoderModel.encode_frame (repo code)",
                 bench(lambda: rvae.encode_frame(frame), R, W))
            rrec("vae84_decode_latent", "EncoderModel.decode_latent (repo code)",
                 bench(lambda: rvae.decode_latent(init_obs[:NZ]), R, W))
            rrec("rnn_next_obs_sample_repo", "MDNRNNDynamicsModel.next_obs(sample=True, T=0.1) (repo code)",
                 bench(lambda: rdyn.next_obs(init_obs[None, :NZ], act, cs, temperature=0.1, sample=True), R, W))

        rvae.train()
        rvae.initialize_optimizer(1e-3)

        def r_vae_step():
            rvae.optimizer.zero_grad()
            loss = rvae.train_model(rvae.format_batch({'obses': x84}))
            loss.backward()
            rvae.optimizer.step()
            return loss.item()
        rrec("vae84_train_b32", "VAEModel format_batch+train_model+backward+Adam (repo code)",
             bench(r_vae_step, R, W))

        # DataLoader cost of the repo's VAE input pipeline (CustomDataset + default collate)
        from torch.utils.data import DataLoader
        imgs = np.random.randint(0, 256, (2048, 84, 84, 3), dtype=np.uint8)
        ds = utils.CustomDataset({'obses': imgs}, ['obses'], list(range(2048)))
        it = {"it": iter(DataLoader(ds, batch_size=32, shuffle=True))}

        def next_batch():
            try:
                return next(it["it"])
            except StopIteration:
                it["it"] = iter(DataLoader(ds, batch_size=32, shuffle=True))
                return next(it["it"])
        rrec("vae84_dataloader_batch32", "repo CustomDataset+DataLoader, one batch of 32 frames",
             bench(next_batch, R, W))

        rdyn.train()
        rdyn.initialize_optimizer(1e-3)

        def r_mdn_step_fn(batch):
            def step():
                rdyn.optimizer.zero_grad()
                bt = rdyn.format_batch({k: v.clone() for k, v in batch.items()})
                _, _, _, lm, mu, ls = rdyn.forward(bt['inputs'], bt['traj_lens'])
                loss = rdyn.mdn_loss_function(lm, mu, ls, bt['outputs'])
                loss.backward()
                clip_grad_value_(rdyn.parameters(), rdyn.grad_clip)
                rdyn.optimizer.step()
                return loss.item()
            return step
        ob, lv, ac, tl = b32
        rrec("mdn_train_b32_T32_repo", "MDNRNNDynamicsModel format_batch+forward+loss+bwd+clip+Adam (repo)",
             bench(r_mdn_step_fn({'obses': ob, 'logvars': lv, 'actions': ac, 'traj_lens': tl}), R, W))

        s1 = np.random.randn(128, 20, NOBS + NA).astype(np.float32)
        s2 = np.random.randn(128, 20, NOBS + NA).astype(np.float32)
        lab = np.random.choice([0.0, 0.25, 0.5, 0.75, 1.0], size=(128, 1)).astype(np.float32)
        rrew.put_queries(s1, s2, lab)
        rrec("reward_train_b128_in547_repo", "RewardModelPref.train_soft_reward_gui, 128 queries = 1 step (repo)",
             bench(lambda: rrew.train_soft_reward_gui(use_justifications=True), R, W))

    out = {"env": env_info, "args": vars(args), "results": results, "order": order, "derived": derived,
           "repo_results": repo_results}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
