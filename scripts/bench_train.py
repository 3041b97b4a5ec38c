#!/usr/bin/env python3
"""PyTorch's time for the training step that `tampkit bench train` times in Rust.

Usage: bench_train.py BATCH.safetensors THREADS STEPS [closed|double] [defaults|paper]

BATCH: the network inputs `tampkit-worker bench-train` wrote (one batch of the design's
shape: 32 skeletons of K = 3, one trajectory of 60 steps each). The networks are the same as
tampkit's `full` model at the design sizes (DESIGN.md §8): a CNN per action-object image and a
bidirectional GRU (Omega), a GRU filter (C) and a softplus MLP (psi); the loss is the same
(L_dq with the H blocks, L_z, L_v) and the optimiser Adam. J = d psi / d q is either written
out in closed form, as tampkit does (`closed`), or taken by double backward (`double`: one
vector-Jacobian product per output of psi, with create_graph so that the loss trains
through J).

`defaults` (the default) is the model the train stage's default settings build: Omega's CNN
sees two more channels, the pixel coordinates (CoordConv), c_hat has a linear term in the
GRU's input (`skip`), and psi is anchored, psi(phi, c) = f(phi, c) - f(phi*(c), c) with a
linear target head phi*(c) that enters psi detached and is fitted by
w_target * ||phi*(c) - phi||^2 at the rest rows (the rows past the batch's `transitions`),
followed by the target gain's six rows sqrt(kappa) * (x - x*) of the two TCPs (kappa = 1).
`paper` is the paper's plain networks.

Prints `step_s` and the seconds of each timed step (after 3 warm-up steps).
"""
import sys
import time

import torch
from safetensors.torch import load_file

N_C, N_E, N_PHI, HIDDEN = 64, 32, 18, 256
# The rows of phi holding the two TCPs, and the target gain kappa of the defaults.
TCP_ROWS, KAPPA = [0, 1, 2, 9, 10, 11], 1.0
# Omega's auxiliary scene head (the train setting w_scene) and its label's size.
W_SCENE, GEOMETRY = 10.0, 10


def soft_argmax(maps):
    """Per channel of maps (N x C x H x W) the expected x then y pixel coordinate (-1 ... 1)
    under a softmax over its positions: N x 2C."""
    n, c, h, w = maps.shape
    p = maps.reshape(n, c, h * w).softmax(-1).reshape(n, c, h, w)
    xs, ys = torch.linspace(-1.0, 1.0, w), torch.linspace(-1.0, 1.0, h)
    return torch.cat([(p.sum(2) * xs).sum(-1), (p.sum(3) * ys).sum(-1)], 1)


def mask_moments(masks):
    """Per channel of masks (N x C x H x W): presence, centroid (x, y), spreads and their
    correlation in -1 ... 1 pixel coordinates, as learn::reason::mask_moments: N x 6C."""
    n, c, h, w = masks.shape
    m = masks.reshape(n, c, h * w)
    xs = torch.linspace(-1.0, 1.0, w).repeat(h)
    ys = torch.linspace(-1.0, 1.0, h).repeat_interleave(w)
    mass = m.sum(-1)
    denom = mass.clamp_min(1e-9)
    mean = lambda v: (m * v).sum(-1) / denom
    mx, my = mean(xs), mean(ys)
    sx = (mean(xs * xs) - mx * mx).clamp_min(0.0).sqrt()
    sy = (mean(ys * ys) - my * my).clamp_min(0.0).sqrt()
    rho = ((mean(xs * ys) - mx * my) / (sx * sy).clamp_min(1e-9)).clamp(-1.0, 1.0)
    return torch.stack([(mass > 0.5).float(), mx, my, sx, sy, rho], 2).reshape(n, 6 * c)


class Omega(torch.nn.Module):
    def __init__(self, channels=3, symbols=6, side=64, coords=False, keypoints=False, skip=False, scene=False, moments=False):
        super().__init__()
        self.coords, self.keypoints = coords, keypoints
        self.moments = torch.nn.Linear(6 * (channels - 1), 64) if moments else None
        layers, ch = [], channels + (2 if coords else 0)
        for out, k in [(16, 5), (32, 5), (64, 5), (64, 3)]:
            layers += [torch.nn.Conv2d(ch, out, k, stride=2, padding=k // 2), torch.nn.ReLU()]
            ch = out
            side = (side + 2 * (k // 2) - k) // 2 + 1
        # The first two convolutions give the keypoints' map (32 channels).
        self.trunk = torch.nn.Sequential(*layers[:4])
        self.cnn = torch.nn.Sequential(*layers[4:], torch.nn.Flatten(), torch.nn.Linear(ch * side * side, 128), torch.nn.ReLU())
        self.symbols = symbols
        width = 128 + (64 if keypoints else 0) + (6 * (channels - 1) + 64 if moments else 0) + symbols
        self.gru = torch.nn.GRU(width, 256, batch_first=True, bidirectional=True)
        self.c_head = torch.nn.Linear(512, N_C)
        self.skip_head = torch.nn.Linear(width, N_C) if skip else None
        self.geometry_head = torch.nn.Linear(width, GEOMETRY) if scene else None
        self.v_head = torch.nn.Linear(512, 1)
        self.z_head = torch.nn.Linear(512, 1)

    def forward(self, images, action_ids, b, k):
        raw = images
        if self.coords:
            n, _, h, w = images.shape
            xs = torch.linspace(-1.0, 1.0, w).view(1, 1, 1, w).expand(n, 1, h, w)
            ys = torch.linspace(-1.0, 1.0, h).view(1, 1, h, 1).expand(n, 1, h, w)
            images = torch.cat([images, xs, ys], 1)
        m = self.trunk(images)
        f = torch.cat([self.cnn(m), soft_argmax(m)], 1) if self.keypoints else self.cnn(m)
        if self.moments is not None:
            mm = mask_moments(raw[:, 1:])
            f = torch.cat([f, mm, torch.tanh(self.moments(mm))], 1)
        x = torch.cat([f, torch.nn.functional.one_hot(action_ids, self.symbols).float()], 1)
        s, _ = self.gru(x.reshape(b, k, -1))
        z = torch.sigmoid(self.z_head(s.mean(1))).squeeze(1)
        s = s.reshape(b * k, -1)
        c_hat = self.c_head(s) + (self.skip_head(x) if self.skip_head is not None else 0.0)
        g = self.geometry_head(x) if self.geometry_head is not None else None
        return c_hat, self.v_head(s).squeeze(1), z, g


class Adapt(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.gru = torch.nn.GRU(N_C + N_PHI, 128, batch_first=True)
        self.out = torch.nn.Linear(128, N_C)

    def forward(self, c_hat, p, b, k):
        h, _ = self.gru(torch.cat([c_hat, p], 1).reshape(b, k, -1))
        return c_hat + self.out(h.reshape(b * k, -1))


class Psi(torch.nn.Module):
    def __init__(self, anchored=False):
        super().__init__()
        self.l = torch.nn.ModuleList([torch.nn.Linear(N_PHI + N_C, HIDDEN), torch.nn.Linear(HIDDEN, HIDDEN), torch.nn.Linear(HIDDEN, N_E)])
        self.target = torch.nn.Linear(N_C, N_PHI) if anchored else None

    def mlp(self, phi, c):
        h = torch.cat([phi, c], 1)
        for lin in self.l[:-1]:
            h = torch.nn.functional.softplus(lin(h))
        return self.l[-1](h)

    def offset(self, c):
        """f(phi*(c), c), what an anchored psi subtracts (0 for a plain one)."""
        return 0.0 if self.target is None else self.mlp(self.target(c).detach(), c)

    def gain_rows(self, phi, c):
        """The target gain's rows sqrt(kappa) * (x - x*) of the two TCPs (anchored only)."""
        return KAPPA**0.5 * (phi - self.target(c).detach())[:, TCP_ROWS]

    def anchored(self, f, phi, c):
        if self.target is None:
            return f
        return torch.cat([f - self.offset(c), self.gain_rows(phi, c)], 1)

    def forward(self, phi, c):
        return self.anchored(self.mlp(phi, c), phi, c)

    def with_jacobian(self, phi, c, tangent):
        """psi and (d psi / d phi) @ tangent in closed form, as tampkit computes it: the
        tangent's columns carried transposed (B x m x width) through the layers."""
        h, jac_t = torch.cat([phi, c], 1), tangent.transpose(1, 2)
        for i, lin in enumerate(self.l[:-1]):
            a = lin(h)
            w = jac_t @ (lin.weight[:, :N_PHI] if i == 0 else lin.weight).t()
            jac_t = torch.sigmoid(a).unsqueeze(1) * w
            h = torch.nn.functional.softplus(a)
        j = (jac_t @ self.l[-1].weight.t()).transpose(1, 2)
        if self.target is not None:
            j = torch.cat([j, KAPPA**0.5 * tangent[:, TCP_ROWS]], 1)
        return self.anchored(self.l[-1](h), phi, c), j


def jacobian_double(psi_net, phi, c, dphi):
    phi = phi.detach().requires_grad_(True)
    psi = psi_net(phi, c)
    rows = [torch.autograd.grad(psi[:, i].sum(), phi, create_graph=True)[0] for i in range(psi.shape[1])]
    return psi, torch.stack(rows, 1) @ dphi


def main():
    path, threads, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    mode = sys.argv[4] if len(sys.argv) > 4 else "closed"
    config = sys.argv[5] if len(sys.argv) > 5 else "defaults"
    assert mode in ("closed", "double") and config in ("defaults", "paper"), sys.argv
    anchored = config == "defaults"
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    x = load_file(path)
    b, k = x["lengths"].shape[0], int(x["lengths"][0])
    assert bool((x["lengths"] == k).all()), "the benchmark batch has one K"
    scene = anchored and "geometry" in x
    omega = Omega(side=x["images"].shape[-1], coords=anchored, skip=anchored, scene=scene)
    adapt, psi = Adapt(), Psi(anchored)
    params = list(omega.parameters()) + list(adapt.parameters()) + list(psi.parameters())
    opt = torch.optim.Adam(params, lr=1e-3)
    r, w_z, w_v, w_target = 2.0, 1.0, 1.0, 1.0
    n_traj = x["traj_lengths"].shape[0]
    transitions = int(x["transitions"][0])
    times = []
    for i in range(3 + steps):
        t0 = time.perf_counter()
        c_hat, v_bar, z, g = omega(x["images"], x["action_ids"], b, k)
        c = adapt(c_hat.index_select(0, x["c_index"]), x["p"], n_traj, k)
        c_t = c.index_select(0, x["trans_c"])
        if mode == "double":
            out, j = jacobian_double(psi, x["phi_prev"], c_t, x["dphi_prev"])
        else:
            out, j = psi.with_jacobian(x["phi_prev"], c_t, x["dphi_prev"])
        jt = j.transpose(1, 2)
        m = jt @ j + r * torch.eye(j.shape[2])
        dq = torch.cholesky_solve(-(jt @ out.unsqueeze(-1)), torch.linalg.cholesky(m)).squeeze(-1)
        d = dq - x["dq"]
        l_dq = ((d.unsqueeze(1) @ x["h"] @ d.unsqueeze(-1)).flatten() * x["weight"]).sum() / n_traj
        e_next = 0.5 * psi(x["phi_next"], c_t).square().sum(-1)
        l_v = ((v_bar.index_select(0, x["trans_v_bar"]) + e_next - x["v"]).square() * x["v_weight"]).sum() / n_traj
        l_z = (z - x["z_star"]).square().mean()
        loss = l_dq + w_z * l_z + w_v * l_v
        if g is not None:
            loss = loss + W_SCENE * ((g - x["geometry"]).square() * x["geometry_shown"]).sum(1).mean()
        if anchored:
            rest = slice(transitions, None)
            miss = (psi.target(c_t[rest]) - x["end_target"]).square().sum(-1)
            loss = loss + w_target * (miss * x["weight"][rest]).sum() / n_traj
        opt.zero_grad()
        loss.backward()
        opt.step()
        loss.item()
        if i >= 3:
            times.append(time.perf_counter() - t0)
    print("step_s " + " ".join(str(t) for t in times))


if __name__ == "__main__":
    main()
