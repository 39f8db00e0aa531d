"""Where the conv encoder's time goes: each layer's forward + backward, as built (kernel 4, stride 2) and as the
equivalent space-to-depth convolution (kernel 2, stride 1 on 2x2 blocks folded into channels), in NCHW and in
channels_last, side by side in one process.

    python scripts/bench_conv.py                    # the cpu preset's encoder (depth 16) on 1,024 frames, 1 thread
    python scripts/bench_conv.py --depth 32 --frames 2500 --threads 2

Prints milliseconds per layer (best of ``--repeats`` after a warm-up) and each variant's ratio to the built
layer in NCHW. The space-to-depth form gives the same outputs (checked before timing); it was tried as a way to
avoid oneDNN's strided-convolution backward (docs/EXPERIMENTS.md, "Speed").
"""

from __future__ import annotations

import argparse
import time
from functools import partial

import torch
import torch.nn.functional as F

from tpc_core.nets import ConvEncoder
from tpc_core.precision import cpu_info


def space_to_depth(x: torch.Tensor) -> torch.Tensor:
    """(N, C, H, W) with even H, W -> (N, 4C, H/2, W/2), channels ordered (c, dy, dx)."""
    n, c, h, w = x.shape
    return x.reshape(n, c, h // 2, 2, w // 2, 2).permute(0, 1, 3, 5, 2, 4).reshape(n, c * 4, h // 2, w // 2)


def folded_weight(w: torch.Tensor) -> torch.Tensor:
    """A (O, C, 4, 4) stride-2 kernel as the (O, 4C, 2, 2) stride-1 kernel on :func:`space_to_depth` input."""
    o, c = w.shape[:2]
    return w.reshape(o, c, 2, 2, 2, 2).permute(0, 1, 3, 5, 2, 4).reshape(o, c * 4, 2, 2)


def layer_step(inp: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, s2d: bool,
               fmt: torch.memory_format, even: int) -> None:
    """One layer's forward (+ ReLU) and backward, as built or in its space-to-depth form."""
    if s2d:
        z = space_to_depth(inp[:, :, :even, :even]).contiguous(memory_format=fmt)
        y = F.conv2d(z, folded_weight(weight), bias)
    else:
        y = F.conv2d(inp, weight, bias, stride=2)
    torch.relu(y).sum().backward()


def best_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        tick = time.perf_counter()
        fn()
        times.append(time.perf_counter() - tick)
    return 1e3 * min(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--depth", type=int, default=16)
    p.add_argument("--frames", type=int, default=1024, help="Frames per batch (the cpu preset: 32 x 32).")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    print(f"cpu: {cpu_info().describe()}; threads {args.threads}, "
          f"{args.frames} frames, depth {args.depth}, torch {torch.__version__}")
    convs = [m for m in ConvEncoder(args.depth).net if isinstance(m, torch.nn.Conv2d)]
    size = 64
    print(f"{'layer':>16s} {'k4 s2 NCHW':>11s} {'k4 s2 CL':>11s} {'s2d NCHW':>11s} {'s2d CL':>11s}   (ms, fwd+bwd)")
    for conv in convs:
        cin, cout = conv.in_channels, conv.out_channels
        x = torch.randn(args.frames, cin, size, size)
        even = size // 2 * 2  # a stride-2 kernel-4 conv never reads an odd last row or column
        with torch.no_grad():
            same = F.conv2d(space_to_depth(x[:, :, :even, :even]), folded_weight(conv.weight), conv.bias)
            assert torch.allclose(conv(x), same, atol=1e-4), "space-to-depth must give the same outputs"
        row = []
        for s2d in (False, True):
            for cl in (False, True):
                fmt = torch.channels_last if cl else torch.contiguous_format
                weight = conv.weight.detach().contiguous(memory_format=fmt).requires_grad_()
                inp = x.contiguous(memory_format=fmt).requires_grad_(cin != 3)  # no image gradient at layer 1

                row.append(best_ms(partial(layer_step, inp, weight, conv.bias, s2d, fmt, even), args.repeats))
        ratios = " ".join(f"{row[0] / t:4.2f}x" for t in row)
        print(f"{f'{cin}->{cout} @{size}':>16s} " + " ".join(f"{t:11.1f}" for t in row) + f"   vs NCHW: {ratios}")
        size = (size - 4) // 2 + 1


if __name__ == "__main__":
    main()
