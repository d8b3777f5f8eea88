#!/usr/bin/python3
"""Golden values for loom's op tests, computed by PyTorch (Debian's python3-torch).

Regenerate (needs `apt-get install -y --no-install-recommends python3-torch`; CI does not):
    /usr/bin/python3 tests/golden/make_golden.py tests/golden

Writes ops.json: one entry per case with its inputs, the upstream gradient r of the output, the
output and the gradient of sum(output * r) with respect to every input. Floats are written with
repr(), which round-trips float32 exactly. Writes adamw.json: a few AdamW steps of torch.optim.AdamW
on fixed parameters and gradients, and lr_schedule.json (diffusers' cosine with warm-up, replicated
from diffusers.optimization.get_cosine_schedule_with_warmup since diffusers is not in Debian), and
unet_small.safetensors: a small ConditionalUnet1D replica's weights (DP state_dict keys), inputs,
output, MSE loss against a target and the loss's gradient for every parameter ("grad.<name>").
"""
import json
import math
import os
import sys

import torch
import torch.nn.functional as F

torch.manual_seed(1234)
MAGIC = "loom-golden-v1"


def t2l(t):
    return [float(v) for v in t.detach().reshape(-1).tolist()]


def rand(*shape, lo=-1.0, hi=1.0):
    return (torch.rand(tuple(shape), dtype=torch.float32) * (hi - lo) + lo)


def case(fn, inputs, attrs=None):
    """inputs: name -> tensor. fn(**tensors) -> output."""
    leaves = {k: v.clone().requires_grad_(True) for k, v in inputs.items()}
    out = fn(**leaves)
    r = rand(*out.shape)
    (out * r).sum().backward()
    return {
        "attrs": attrs or {},
        "inputs": {k: {"shape": list(v.shape), "data": t2l(v)} for k, v in inputs.items()},
        "r": t2l(r),
        "output": {"shape": list(out.shape), "data": t2l(out)},
        "grads": {k: t2l(v.grad) for k, v in leaves.items()},
    }


def sinusoidal(t, dim):  # DP positional_embedding.SinusoidalPosEmb
    half = dim // 2
    emb = math.log(10000) / (half - 1)
    emb = torch.exp(torch.arange(half) * -emb)
    emb = t[:, None] * emb[None, :]
    return torch.cat((emb.sin(), emb.cos()), dim=-1)


def ops_cases():
    c = {}
    c["conv1d_k5_s1_p2"] = case(lambda x, w, b: F.conv1d(x, w, b, stride=1, padding=2),
                                {"x": rand(2, 3, 7), "w": rand(4, 3, 5), "b": rand(4)}, {"stride": 1, "pad": 2})
    c["conv1d_k3_s2_p1"] = case(lambda x, w, b: F.conv1d(x, w, b, stride=2, padding=1),
                                {"x": rand(2, 3, 8), "w": rand(5, 3, 3), "b": rand(5)}, {"stride": 2, "pad": 1})
    c["conv_transpose1d_k4_s2_p1"] = case(lambda x, w, b: F.conv_transpose1d(x, w, b, stride=2, padding=1),
                                          {"x": rand(2, 4, 4), "w": rand(4, 3, 4), "b": rand(3)},
                                          {"stride": 2, "pad": 1})
    c["group_norm_g4"] = case(lambda x, w, b: F.group_norm(x, 4, w, b, eps=1e-5),
                              {"x": rand(2, 8, 5, lo=-2, hi=3), "w": rand(8), "b": rand(8)}, {"groups": 4})
    xm = rand(3, 7, lo=-6, hi=6)
    xm[0, 0], xm[0, 1], xm[0, 2] = 25.0, -30.0, 19.5
    c["mish"] = case(lambda x: F.mish(x), {"x": xm})
    c["linear"] = case(lambda x, w, b: F.linear(x, w, b), {"x": rand(3, 5), "w": rand(4, 5), "b": rand(4)})
    c["mse_loss"] = case(lambda a, b: F.mse_loss(a, b), {"a": rand(2, 3, 4), "b": rand(2, 3, 4)})
    c["mul_broadcast"] = case(lambda a, b: a * b, {"a": rand(2, 3, 4), "b": rand(3, 1)})
    c["add_broadcast"] = case(lambda a, b: a + b, {"a": rand(2, 3, 4), "b": rand(1, 3, 4)})
    c["gelu"] = case(lambda x: F.gelu(x), {"x": rand(3, 7, lo=-4, hi=4)})
    c["tanh"] = case(lambda x: torch.tanh(x), {"x": rand(3, 7, lo=-4, hi=4)})
    c["leaky_relu"] = case(lambda x: F.leaky_relu(x, 0.01), {"x": rand(3, 7, lo=-4, hi=4)})
    # the time embedding has no gradient; r and grads are still written for uniformity
    t = torch.tensor([0.0, 1.0, 17.0, 99.0])
    out = sinusoidal(t, 16)
    c["sinusoidal_embedding_16"] = {"attrs": {"dim": 16}, "inputs": {"t": {"shape": [4], "data": t2l(t)}},
                                    "r": t2l(torch.zeros_like(out)),
                                    "output": {"shape": list(out.shape), "data": t2l(out)}, "grads": {}}
    return c


def adamw_case():
    """torch.optim.AdamW, DP's settings, on two parameters with fixed gradients per step."""
    p1 = rand(3, 4).requires_grad_(True)
    p2 = rand(5).requires_grad_(True)
    init = {"p1": t2l(p1), "p2": t2l(p2)}
    opt = torch.optim.AdamW([p1, p2], lr=1e-3, betas=(0.95, 0.999), eps=1e-8, weight_decay=0.1)
    steps = []
    for s in range(5):
        g1, g2 = rand(3, 4), rand(5) * (s + 1)
        p1.grad, p2.grad = g1.clone(), g2.clone()
        opt.step()
        steps.append({"grads": {"p1": t2l(g1), "p2": t2l(g2)}, "params": {"p1": t2l(p1), "p2": t2l(p2)}})
    return {"lr": 1e-3, "beta1": 0.95, "beta2": 0.999, "eps": 1e-8, "weight_decay": 0.1,
            "shapes": {"p1": [3, 4], "p2": [5]}, "init": init, "steps": steps}


def lr_schedule_case():
    """diffusers get_cosine_schedule_with_warmup (num_cycles 0.5) through torch's LambdaLR."""
    warmup, total, base = 10, 50, 1e-4

    def lr_lambda(step):
        if step < warmup:
            return float(step) / float(max(1, warmup))
        progress = float(step - warmup) / float(max(1, total - warmup))
        return max(0.0, 0.5 * (1.0 + math.cos(math.pi * 0.5 * 2.0 * progress)))

    p = torch.zeros(1, requires_grad=True)
    opt = torch.optim.SGD([p], lr=base)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda)
    lrs = []
    for _ in range(total + 3):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    return {"warmup": warmup, "total": total, "base_lr": base, "lr": lrs}


# ---- ConditionalUnet1D replica (DP conditional_unet1d.py / conv1d_components.py, same module tree,
# so state_dict keys are DP's), small config, torch's default init under the fixed seed ----------
import torch.nn as nn


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.dim = dim

    def forward(self, x):
        return sinusoidal(x, self.dim)


class Conv1dBlock(nn.Module):
    def __init__(self, inp, out, k, n_groups=8):
        super().__init__()
        self.block = nn.Sequential(nn.Conv1d(inp, out, k, padding=k // 2), nn.GroupNorm(n_groups, out), nn.Mish())

    def forward(self, x):
        return self.block(x)


class CondResBlock(nn.Module):
    def __init__(self, cin, cout, cond_dim, k, n_groups):
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(cin, cout, k, n_groups), Conv1dBlock(cout, cout, k, n_groups)])
        self.out_channels = cout
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * cout), nn.Unflatten(-1, (-1, 1)))
        self.residual_conv = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x, cond):
        out = self.blocks[0](x)
        embed = self.cond_encoder(cond).reshape(x.shape[0], 2, self.out_channels, 1)
        out = embed[:, 0, ...] * out + embed[:, 1, ...]
        out = self.blocks[1](out)
        return out + self.residual_conv(x)


class Unet(nn.Module):
    def __init__(self, input_dim, global_cond_dim, dsed, down_dims, k, n_groups):
        super().__init__()
        all_dims = [input_dim] + list(down_dims)
        self.diffusion_step_encoder = nn.Sequential(SinusoidalPosEmb(dsed), nn.Linear(dsed, dsed * 4), nn.Mish(),
                                                    nn.Linear(dsed * 4, dsed))
        cond_dim = dsed + global_cond_dim
        in_out = list(zip(all_dims[:-1], all_dims[1:]))
        mid = all_dims[-1]
        self.mid_modules = nn.ModuleList([CondResBlock(mid, mid, cond_dim, k, n_groups),
                                          CondResBlock(mid, mid, cond_dim, k, n_groups)])
        self.down_modules = nn.ModuleList()
        for ind, (di, do) in enumerate(in_out):
            last = ind >= len(in_out) - 1
            self.down_modules.append(nn.ModuleList([
                CondResBlock(di, do, cond_dim, k, n_groups), CondResBlock(do, do, cond_dim, k, n_groups),
                nn.Identity() if last else Downsample1d(do)]))
        self.up_modules = nn.ModuleList()
        for ind, (di, do) in enumerate(reversed(in_out[1:])):
            last = ind >= len(in_out) - 1
            self.up_modules.append(nn.ModuleList([
                CondResBlock(do * 2, di, cond_dim, k, n_groups), CondResBlock(di, di, cond_dim, k, n_groups),
                nn.Identity() if last else Upsample1d(di)]))
        self.final_conv = nn.Sequential(Conv1dBlock(down_dims[0], down_dims[0], k, n_groups),
                                        nn.Conv1d(down_dims[0], input_dim, 1))

    def forward(self, sample, timestep, global_cond):
        x = sample.moveaxis(-1, -2)
        cond = torch.cat([self.diffusion_step_encoder(timestep), global_cond], dim=-1)
        h = []
        for r1, r2, down in self.down_modules:
            x = r2(r1(x, cond), cond)
            h.append(x)
            x = down(x)
        for m in self.mid_modules:
            x = m(x, cond)
        for r1, r2, up in self.up_modules:
            x = torch.cat((x, h.pop()), dim=1)
            x = up(r2(r1(x, cond), cond))
        return self.final_conv(x).moveaxis(-1, -2)


class Downsample1d(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.conv = nn.Conv1d(dim, dim, 3, 2, 1)

    def forward(self, x):
        return self.conv(x)


class Upsample1d(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.conv = nn.ConvTranspose1d(dim, dim, 4, 2, 1)

    def forward(self, x):
        return self.conv(x)


def write_safetensors(path, tensors, metadata):
    """Minimal safetensors writer (F32), the format loom's reader validates."""
    import struct
    header, offset, blobs = {"__metadata__": metadata}, 0, []
    for name, t in tensors.items():
        b = t.detach().contiguous().to(torch.float32).numpy().tobytes()
        header[name] = {"dtype": "F32", "shape": list(t.shape), "data_offsets": [offset, offset + len(b)]}
        offset += len(b)
        blobs.append(b)
    h = json.dumps(header).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)) + h + b"".join(blobs))


def unet_case(out_dir):
    """Small config: input 2, cond 6, embed 16, down 8/16/32, k 5, groups 8; B 2, T 16."""
    torch.manual_seed(77)
    net = Unet(2, 6, 16, (8, 16, 32), 5, 8).eval()
    for p in net.parameters():  # GroupNorm affine away from 1/0 so its parameters matter
        if p.dim() == 1 and p.shape[0] in (8, 16, 32):
            p.data += 0.1 * torch.randn_like(p)
    sample, t, cond = torch.randn(2, 16, 2), torch.tensor([3.0, 71.0]), torch.randn(2, 6)
    target = torch.randn(2, 16, 2)
    out = net(sample, t, cond)
    loss = F.mse_loss(out, target)
    loss.backward()
    tensors = dict(net.state_dict())
    tensors.update({"input.sample": sample, "input.timestep": t, "input.global_cond": cond, "output": out,
                    "input.target": target, "loss": loss.reshape(1)})
    tensors.update({"grad." + n: p.grad for n, p in net.named_parameters()})
    write_safetensors(os.path.join(out_dir, "unet_small.safetensors"), tensors,
                      {"magic": MAGIC, "config": json.dumps({"input_dim": 2, "global_cond_dim": 6, "step_embed_dim": 16,
                                                             "down_dims": [8, 16, 32], "kernel_size": 5, "n_groups": 8})})
    print("wrote", os.path.join(out_dir, "unet_small.safetensors"), sum(p.numel() for p in net.parameters()), "parameters")
def main():
    out_dir = sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.abspath(__file__))
    files = {"ops.json": ops_cases(), "adamw.json": adamw_case(), "lr_schedule.json": lr_schedule_case()}
    for name, body in files.items():
        with open(os.path.join(out_dir, name), "w") as f:
            json.dump({"magic": MAGIC, "torch": torch.__version__, "cases": body}, f, indent=None)
            f.write("\n")
        print("wrote", os.path.join(out_dir, name))
    unet_case(out_dir)
    transformer_goldens(out_dir)



# ---- transformer ops and models (appended; each reseeds, so the fixtures above do not change) ----

def causal_mask(t):  # DP TransformerForDiffusion: 0 on and below the diagonal, -inf above
    m = (torch.triu(torch.ones(t, t)) == 1).transpose(0, 1)
    return m.float().masked_fill(m == 0, float("-inf")).masked_fill(m == 1, 0.0)


def memory_mask(t, s):  # DP: action token t sees condition tokens s <= t + 1
    tt, ss = torch.meshgrid(torch.arange(t), torch.arange(s), indexing="ij")
    m = tt >= (ss - 1)
    return m.float().masked_fill(m == 0, float("-inf")).masked_fill(m == 1, 0.0)


def mha(query, key, value, heads, w_in, b_in, w_out, b_out, mask):
    """nn.MultiheadAttention(batch_first=True) arithmetic with explicit weights."""
    e = query.shape[-1]
    out, _ = F.multi_head_attention_forward(query.transpose(0, 1), key.transpose(0, 1), value.transpose(0, 1), e, heads,
                                            w_in, b_in, None, None, False, 0.0, w_out, b_out, training=False,
                                            need_weights=False, attn_mask=mask)
    return out.transpose(0, 1)


def transformer_op_cases():
    torch.manual_seed(4321)
    c = {}
    c["layer_norm"] = case(lambda x, w, b: F.layer_norm(x, (16,), w, b, eps=1e-5),
                           {"x": rand(3, 4, 16, lo=-2, hi=3), "w": rand(16), "b": rand(16)})
    c["softmax"] = case(lambda x: torch.softmax(x, -1), {"x": rand(3, 2, 7, lo=-4, hi=4)})
    w = {"w_in": rand(24, 8), "b_in": rand(24), "w_out": rand(8, 8), "b_out": rand(8)}
    c["mha_memory_mask"] = case(lambda q, kv, w_in, b_in, w_out, b_out: mha(q, kv, kv, 2, w_in, b_in, w_out, b_out,
                                                                          memory_mask(5, 3)),
                                {"q": rand(2, 5, 8), "kv": rand(2, 3, 8), **w}, {"heads": 2, "t": 5, "s": 3})
    c["mha_causal_self"] = case(lambda x, w_in, b_in, w_out, b_out: mha(x, x, x, 4, w_in, b_in, w_out, b_out,
                                                                        causal_mask(6)),
                                {"x": rand(2, 6, 8), **w}, {"heads": 4, "t": 6})
    return c


class TransformerForDiffusionReplica(nn.Module):
    """DP's TransformerForDiffusion module tree (time_as_cond, obs_as_cond, causal), same state_dict keys."""

    def __init__(self, input_dim, output_dim, horizon, n_obs_steps, cond_dim, n_layer, n_head, n_emb, n_cond_layers):
        super().__init__()
        self._dummy_variable = nn.Parameter()
        t, t_cond = horizon, 1 + n_obs_steps
        self.input_emb = nn.Linear(input_dim, n_emb)
        self.pos_emb = nn.Parameter(torch.zeros(1, t, n_emb))
        self.cond_obs_emb = nn.Linear(cond_dim, n_emb)
        self.cond_pos_emb = nn.Parameter(torch.zeros(1, t_cond, n_emb))
        self.n_emb = n_emb
        if n_cond_layers > 0:
            self.encoder = nn.TransformerEncoder(nn.TransformerEncoderLayer(
                n_emb, n_head, 4 * n_emb, 0.0, activation="gelu", batch_first=True, norm_first=True), n_cond_layers)
        else:
            self.encoder = nn.Sequential(nn.Linear(n_emb, 4 * n_emb), nn.Mish(), nn.Linear(4 * n_emb, n_emb))
        self.decoder = nn.TransformerDecoder(nn.TransformerDecoderLayer(
            n_emb, n_head, 4 * n_emb, 0.0, activation="gelu", batch_first=True, norm_first=True), n_layer)
        self.register_buffer("mask", causal_mask(t))
        self.register_buffer("memory_mask", memory_mask(t, t_cond))
        self.ln_f = nn.LayerNorm(n_emb)
        self.head = nn.Linear(n_emb, output_dim)

    def forward(self, sample, timestep, cond):
        time_emb = sinusoidal(timestep, self.n_emb).unsqueeze(1)
        cond_emb = torch.cat([time_emb, self.cond_obs_emb(cond)], dim=1)
        memory = self.encoder(cond_emb + self.cond_pos_emb[:, :cond_emb.shape[1], :])
        x = self.input_emb(sample) + self.pos_emb[:, :sample.shape[1], :]
        x = self.decoder(tgt=x, memory=memory, tgt_mask=self.mask, memory_mask=self.memory_mask)
        return self.head(self.ln_f(x))


def randomize(net):
    """Weights far from init so every parameter matters: N(0, 0.2), norms' weights around 1."""
    for n, p in net.named_parameters():
        if p.numel() == 0:
            continue
        p.data.normal_(0.0, 0.2)
        if "norm" in n or "ln_f" in n:
            p.data += 1.0 if n.endswith("weight") else 0.0


def transformer_model_case(out_dir, name, n_cond_layers):
    torch.manual_seed(99 + n_cond_layers)
    cfg = {"input_dim": 2, "output_dim": 2, "horizon": 16, "n_obs_steps": 2, "cond_dim": 5, "n_layer": 2, "n_head": 4,
           "n_emb": 32, "n_cond_layers": n_cond_layers}
    net = TransformerForDiffusionReplica(**cfg).eval()
    randomize(net)
    sample, t, cond = torch.randn(3, 16, 2), torch.tensor([0.0, 17.0, 99.0]), torch.randn(3, 2, 5)
    target = torch.randn(3, 16, 2)
    out = net(sample, t, cond)
    loss = F.mse_loss(out, target)
    loss.backward()
    tensors = {k: v for k, v in net.state_dict().items() if v.numel() > 0 and k not in ("mask", "memory_mask")}
    tensors.update({"input.sample": sample, "input.timestep": t, "input.cond": cond, "input.target": target,
                    "output": out, "loss": loss.reshape(1), "buffer.mask": net.mask, "buffer.memory_mask": net.memory_mask})
    tensors.update({"grad." + n: p.grad for n, p in net.named_parameters() if p.numel() > 0})
    write_safetensors(os.path.join(out_dir, name), tensors, {"magic": MAGIC, "config": json.dumps(cfg)})
    print("wrote", os.path.join(out_dir, name), sum(p.numel() for p in net.parameters()), "parameters")


def transformer_encoder_case(out_dir):
    """nn.TransformerEncoder of pre-norm layers with a final LayerNorm and a key-padding mask."""
    torch.manual_seed(2024)
    cfg = {"d_model": 32, "n_head": 4, "n_layer": 2, "ffn": 64, "final_norm": True}
    enc = nn.TransformerEncoder(nn.TransformerEncoderLayer(32, 4, 64, 0.0, activation="gelu", batch_first=True,
                                                           norm_first=True), 2, norm=nn.LayerNorm(32),
                                enable_nested_tensor=False).eval()
    randomize(enc)
    x = torch.randn(3, 5, 32)
    pad = torch.tensor([[False] * 5, [False, False, False, True, True], [False, True, False, False, True]])
    x.requires_grad_(True)
    out = enc(x, src_key_padding_mask=pad)
    r = torch.randn(3, 5, 32)
    (out * r).sum().backward()
    tensors = dict(enc.state_dict())
    tensors.update({"input.x": x.detach(), "input.padding": pad.float(), "input.r": r, "output": out,
                    "grad.input.x": x.grad})
    tensors.update({"grad." + n: p.grad for n, p in enc.named_parameters()})
    write_safetensors(os.path.join(out_dir, "transformer_encoder_small.safetensors"), tensors,
                      {"magic": MAGIC, "config": json.dumps(cfg)})
    print("wrote", os.path.join(out_dir, "transformer_encoder_small.safetensors"))


def transformer_goldens(out_dir):
    with open(os.path.join(out_dir, "transformer_ops.json"), "w") as f:
        json.dump({"magic": MAGIC, "torch": torch.__version__, "cases": transformer_op_cases()}, f, indent=None)
        f.write("\n")
    print("wrote", os.path.join(out_dir, "transformer_ops.json"))
    transformer_model_case(out_dir, "transformer_small.safetensors", 0)
    transformer_model_case(out_dir, "transformer_small_cond_layers.safetensors", 1)
    transformer_encoder_case(out_dir)


if __name__ == "__main__":
    main()
