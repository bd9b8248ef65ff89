#!/usr/bin/env python3
"""Parameter count of the reference PSMNet (stackhourglass, JiaRenChang/PSMNet), by arithmetic.

An independent source for the parameter-count test in engine/src/net/tests.rs: each line
below transcribes one layer of the reference code (models/submodule.py and
models/stackhourglass.py) as weights + batch-norm (weight, bias) counts; only the input channel
count varies (3 in PSMNet, whose README states 5.22 M parameters; 1 in the paper).
    python3 scripts/psmnet-params.py
"""


def conv(i, o, k, nd=2):
    return i * o * k**nd


def convbn(i, o, k, nd=2):
    return conv(i, o, k, nd) + 2 * o


def basic_block(i, o, stride):
    down = convbn(i, o, 1) if (stride != 1 or i != o) else 0
    return convbn(i, o, 3) + convbn(o, o, 3) + down


def layer(i, o, blocks, stride):
    return basic_block(i, o, stride) + sum(basic_block(o, o, 1) for _ in range(1, blocks))


def feature_extraction(cin):
    first = convbn(cin, 32, 3) + 2 * convbn(32, 32, 3)
    stacks = layer(32, 32, 3, 1) + layer(32, 64, 16, 2) + layer(64, 128, 3, 1) + layer(128, 128, 3, 1)
    spp = 4 * convbn(128, 32, 1)
    last = convbn(320, 128, 3) + conv(128, 32, 1)
    return first + stacks + spp + last


def hourglass(c):
    return (convbn(c, 2 * c, 3, 3) + 3 * convbn(2 * c, 2 * c, 3, 3)
            + convbn(2 * c, 2 * c, 3, 3) + convbn(2 * c, c, 3, 3))  # two transposed convs + BN


def psmnet(cin):
    dres = convbn(64, 32, 3, 3) + 3 * convbn(32, 32, 3, 3)
    heads = 3 * (convbn(32, 32, 3, 3) + conv(32, 1, 3, 3))
    return feature_extraction(cin) + dres + 3 * hourglass(32) + heads


for cin in (3, 1):
    print(f"input channels {cin}: {psmnet(cin)} parameters")


# Our ResNeXt variant (not in PSMNet): each basic block becomes 1×1 reduce, grouped 3×3
# (cardinality 8), 1×1 expand, all with batch norm; same shortcuts.
def resnext_block(i, o, stride, groups=8):
    down = convbn(i, o, 1) if (stride != 1 or i != o) else 0
    return convbn(i, o, 1) + (o * (o // groups) * 9 + 2 * o) + convbn(o, o, 1) + down


def resnext_layer(i, o, blocks, stride):
    return resnext_block(i, o, stride) + sum(resnext_block(o, o, 1) for _ in range(1, blocks))


stacks_basic = layer(32, 32, 3, 1) + layer(32, 64, 16, 2) + layer(64, 128, 3, 1) + layer(128, 128, 3, 1)
stacks_next = (resnext_layer(32, 32, 3, 1) + resnext_layer(32, 64, 16, 2) + resnext_layer(64, 128, 3, 1)
               + resnext_layer(128, 128, 3, 1))
print(f"resnext-spp, input channels 1: {psmnet(1) - stacks_basic + stacks_next} parameters")
