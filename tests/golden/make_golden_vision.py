#!/usr/bin/python3
"""PyTorch goldens for loom's image-encoder ops and ResNet-18-GN (companion of make_golden.py).

Regenerate (needs Debian's python3-torch; CI does not):
    /usr/bin/python3 tests/golden/make_golden_vision.py tests/golden

Writes vision_ops.json (same case format as ops.json: inputs, upstream gradient r, output, and the
gradient of sum(output * r) for every input) for conv2d, max_pool2d (with ties), GroupNorm on 4-D
input, robomimic's SpatialSoftmax and global average pooling; and resnet18_gn_small.safetensors:
a width-16 replica of Diffusion Policy's image encoder (torchvision resnet18 children without
avgpool/fc, every BatchNorm replaced by GroupNorm(C/16), robomimic SpatialSoftmax(32 keypoints),
Flatten, Linear(64, 64), then the ObservationEncoder's ReLU) with weights given by a hash of their
DP state_dict names (see resnet_case; stored as the rule, not the values, to keep the file small),
a batch of 2 3x64x96 images, the output, an MSE loss against a target and its gradients for the
input image and a few parameters ("grad.<name>").
"""
import json
import math
import os
import sys

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from make_golden import MAGIC, case, rand, write_safetensors


def spatial_softmax_ref(feat, w, b, temperature=1.0):
    """robomimic 0.2.0 SpatialSoftmax.forward (num_kp set, no noise, no variance), then Flatten."""
    feat = F.conv2d(feat, w, b)
    _, k, h, wd = feat.shape
    pos_x, pos_y = np.meshgrid(np.linspace(-1., 1., wd), np.linspace(-1., 1., h))
    pos_x = torch.from_numpy(pos_x.reshape(1, h * wd)).float()
    pos_y = torch.from_numpy(pos_y.reshape(1, h * wd)).float()
    att = F.softmax(feat.reshape(-1, h * wd) / temperature, dim=-1)
    ex = torch.sum(pos_x * att, dim=1, keepdim=True)
    ey = torch.sum(pos_y * att, dim=1, keepdim=True)
    return torch.cat([ex, ey], 1).view(-1, k, 2).flatten(1)


def vision_ops_cases():
    torch.manual_seed(4321)
    c = {}
    c["conv2d_k7_s2_p3"] = case(lambda x, w: F.conv2d(x, w, stride=2, padding=3),
                                {"x": rand(2, 3, 11, 10), "w": rand(4, 3, 7, 7)}, {"stride": 2, "pad": 3})
    c["conv2d_k3_s1_p1_bias"] = case(lambda x, w, b: F.conv2d(x, w, b, stride=1, padding=1),
                                     {"x": rand(2, 4, 6, 5), "w": rand(5, 4, 3, 3), "b": rand(5)}, {"stride": 1, "pad": 1})
    c["conv2d_k3_s2_p1"] = case(lambda x, w: F.conv2d(x, w, stride=2, padding=1),
                                {"x": rand(3, 4, 7, 6), "w": rand(6, 4, 3, 3)}, {"stride": 2, "pad": 1})
    c["conv2d_k1_s2_p0"] = case(lambda x, w: F.conv2d(x, w, stride=2, padding=0),
                                {"x": rand(2, 4, 7, 7), "w": rand(6, 4, 1, 1)}, {"stride": 2, "pad": 0})
    # small integers: many ties inside the windows (PyTorch gives the gradient to the first maximum)
    xt = torch.randint(0, 4, (2, 3, 9, 8)).float()
    c["max_pool2d_k3_s2_p1_ties"] = case(lambda x: F.max_pool2d(x, 3, 2, 1), {"x": xt}, {"k": 3, "stride": 2, "pad": 1})
    c["max_pool2d_k2_s2_p0"] = case(lambda x: F.max_pool2d(x, 2, 2, 0), {"x": rand(2, 2, 7, 6)}, {"k": 2, "stride": 2, "pad": 0})
    c["group_norm_4d_g2"] = case(lambda x, w, b: F.group_norm(x, 2, w, b, eps=1e-5),
                                 {"x": rand(2, 8, 5, 4, lo=-2, hi=3), "w": rand(8), "b": rand(8)}, {"groups": 2})
    c["spatial_softmax_kp3"] = case(lambda x, w, b: spatial_softmax_ref(x, w, b),
                                    {"x": rand(2, 6, 4, 5, lo=-2, hi=2), "w": rand(3, 6, 1, 1), "b": rand(3)}, {"num_kp": 3})
    c["spatial_softmax_kp4_3x3"] = case(lambda x, w, b: spatial_softmax_ref(x, w, b),
                                        {"x": rand(2, 8, 3, 3, lo=-3, hi=3), "w": rand(4, 8, 1, 1), "b": rand(4)}, {"num_kp": 4})
    c["global_avg_pool2d"] = case(lambda x: x.mean(dim=(2, 3)), {"x": rand(2, 3, 4, 5)})
    return c


# ---- ResNet-18-GN replica: torchvision resnet18's module tree with DP's BatchNorm -> GroupNorm -----
def gn(c):
    return nn.GroupNorm(c // 16, c)


class BasicBlock(nn.Module):  # torchvision.models.resnet.BasicBlock, norm_layer = GroupNorm(C/16)
    def __init__(self, cin, cout, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = gn(cout)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = gn(cout)
        self.downsample = (nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), gn(cout))
                           if stride != 1 or cin != cout else None)

    def forward(self, x):
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        idn = x if self.downsample is None else self.downsample(x)
        return self.relu(out + idn)


class ResNet18Conv(nn.Module):  # robomimic ResNet18Conv: nets = resnet18 children[:-2]
    def __init__(self, width):
        super().__init__()
        layers, cin = [], width
        for i, (m, stride) in enumerate([(1, 1), (2, 2), (4, 2), (8, 2)]):
            layers.append(nn.Sequential(BasicBlock(cin, width * m, stride), BasicBlock(width * m, width * m, 1)))
            cin = width * m
        self.nets = nn.Sequential(nn.Conv2d(3, width, 7, 2, 3, bias=False), gn(width), nn.ReLU(inplace=True),
                                  nn.MaxPool2d(3, 2, 1), *layers)
        for m in self.modules():  # torchvision's init
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x):
        return self.nets(x)


class SpatialSoftmax(nn.Module):  # robomimic 0.2.0 SpatialSoftmax, num_kp set, temperature 1 fixed
    def __init__(self, c, h, w, num_kp):
        super().__init__()
        self.nets = nn.Conv2d(c, num_kp, kernel_size=1)
        self.num_kp = num_kp
        self.register_buffer("temperature", torch.ones(1))
        pos_x, pos_y = np.meshgrid(np.linspace(-1., 1., w), np.linspace(-1., 1., h))
        self.register_buffer("pos_x", torch.from_numpy(pos_x.reshape(1, h * w)).float())
        self.register_buffer("pos_y", torch.from_numpy(pos_y.reshape(1, h * w)).float())

    def forward(self, f):
        f = self.nets(f)
        att = F.softmax(f.reshape(-1, f.shape[2] * f.shape[3]) / self.temperature, dim=-1)
        ex = torch.sum(self.pos_x * att, dim=1, keepdim=True)
        ey = torch.sum(self.pos_y * att, dim=1, keepdim=True)
        return torch.cat([ex, ey], 1).view(-1, self.num_kp, 2)


class VisualCore(nn.Module):  # robomimic 0.2.0 VisualCore: backbone, pool, Flatten, Linear
    def __init__(self, width, h, w, num_kp, feature_dim):
        super().__init__()
        self.backbone = ResNet18Conv(width)
        fh, fw = h, w
        for _ in range(5):  # stem conv, max-pool, layer2..layer4 each halve (rounding up)
            fh, fw = (fh + 1) // 2, (fw + 1) // 2
        self.pool = SpatialSoftmax(8 * width, fh, fw, num_kp)
        self.nets = nn.Sequential(self.backbone, self.pool, nn.Flatten(1, -1), nn.Linear(2 * num_kp, feature_dim))

    def forward(self, x):
        return self.nets(x)


MASK64 = (1 << 64) - 1


def fnv1a64(name):
    h = 0xCBF29CE484222325
    for byte in name.encode():
        h = ((h ^ byte) * 0x100000001B3) & MASK64
    return h


def hashed_uniform(name, n):
    """m[i] in [-1, 1), exactly k / 2^23 - 1 for the top 24 bits k of splitmix64(fnv1a64(name) + i):
    integer arithmetic plus exact float steps, so loom's test regenerates the same bits."""
    x = (np.arange(n, dtype=np.uint64) + np.uint64(fnv1a64(name))) + np.uint64(0x9E3779B97F4A7C15)
    z = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    k = (z >> np.uint64(40)).astype(np.float32)
    return k * np.float32(2.0 ** -23) - np.float32(1.0)


def pow2(v):
    return 2.0 ** round(math.log2(v))


def resnet_case(out_dir):
    """width 16, 64x96 images, batch 2: the encoder of DP's obs_nets.image with ReLU on top. The
    feature maps are 2x3, so the spatial softmax has a real (and non-square) support.

    The fixture must stay small, so the 710k weights are not stored: each parameter is
    offset + scale * hashed_uniform(name) with a power-of-two scale (so offset + m * scale rounds the
    same way with or without FMA contraction), and (offset, scale) per name go into the metadata.
    Scales follow the inits' magnitudes: trunk convs sqrt(6 / fan_out), keypoint conv and Linear
    1/sqrt(fan_in), GroupNorm weight 1 +- 1/8, bias +- 1/8."""
    width, hh, ww, kp, feat = 16, 64, 96, 32, 64
    net = VisualCore(width, hh, ww, kp, feat)
    init = {}
    with torch.no_grad():
        for name, p in net.named_parameters():
            full = "obs_nets.image." + name
            if p.dim() == 4 and not name.startswith("pool."):
                off, sc = 0.0, pow2(math.sqrt(6.0 / (p.shape[0] * p.shape[2] * p.shape[3])))
            elif name.startswith("pool.") or name.startswith("nets.3."):
                fan_in = net.pool.nets.weight.shape[1] if name.startswith("pool.") else net.nets[3].weight.shape[1]
                off, sc = 0.0, pow2(1.0 / math.sqrt(fan_in))
            else:  # GroupNorm
                off, sc = (1.0 if name.endswith("weight") else 0.0), 0.125
            m = torch.from_numpy(hashed_uniform(full, p.numel()).reshape(tuple(p.shape)))
            p.copy_(m * sc + off)
            init[full] = [off, sc]
    torch.manual_seed(99)
    image = torch.rand(2, 3, hh, ww) * 2 - 1  # DP normalises images to [-1, 1]
    image.requires_grad_(True)
    out = F.relu(net(image))
    target = torch.randn_like(out)
    loss = F.mse_loss(out, target)
    loss.backward()
    grads = ["backbone.nets.0.weight", "backbone.nets.1.weight", "backbone.nets.4.0.conv1.weight",
             "backbone.nets.5.0.downsample.0.weight", "backbone.nets.7.1.bn2.bias", "pool.nets.weight",
             "pool.nets.bias", "nets.3.weight", "nets.3.bias"]
    named = dict(net.named_parameters())
    tensors = {"input.image": image.detach(), "input.target": target, "output": out, "loss": loss.reshape(1),
               "grad.input.image": image.grad}
    tensors.update({"grad.obs_nets.image." + n: named[n].grad for n in grads})
    cfg = {"width": width, "image_h": hh, "image_w": ww, "num_kp": kp, "feature_dim": feat}
    path = os.path.join(out_dir, "resnet18_gn_small.safetensors")
    write_safetensors(path, tensors, {"magic": MAGIC, "config": json.dumps(cfg), "init": json.dumps(init)})
    print("wrote", path, sum(p.numel() for p in net.parameters()), "parameters")


def main():
    out_dir = sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.abspath(__file__))
    with open(os.path.join(out_dir, "vision_ops.json"), "w") as f:
        json.dump({"magic": MAGIC, "torch": torch.__version__, "cases": vision_ops_cases()}, f, indent=None)
        f.write("\n")
    print("wrote", os.path.join(out_dir, "vision_ops.json"))
    resnet_case(out_dir)


if __name__ == "__main__":
    main()
