"""The Push-Net networks (Li, Hsu and Lee, RSS 2018, section IV), written from the paper
and the checkpoints' tensor layout.

One step, for N candidate actions scored from one LSTM state:
    f1 = cnn(current mask), fg = cnn(goal mask), fa = linear_act(action)
    x = linear_act_img_curr([f1, fa])
    Push-Net, Push-Net-sim:  (h, c) = lstm(x, (h, c));  fnext = linear_fnext_out(h)
    Push-Net-nomem:          fnext = x
    SIM = sigmoid(linear_img_img(|fnext - fg|))      ordered (w, x, y)
    COM = sigmoid(linear_com_out(h))                  Push-Net only, (x, y) in [0, 1]

Masks are (106, 128) images scaled to [0, 1]; actions are pixel
(x_start, y_start, x_end, y_end) divided by (128, 106, 128, 106).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["PushNetModule", "VARIANTS", "MASK_SHAPE", "parameter_shapes"]

VARIANTS = ("push_net", "push_net_sim", "push_net_nomem")
MASK_SHAPE = (106, 128)  # rows, columns
ACTION_SCALE = (128.0, 106.0, 128.0, 106.0)


def parameter_shapes(variant: str) -> dict[str, tuple[int, ...]]:
    """The names and shapes of a variant's weights, in the published checkpoints' order (the
    ``state_dict`` of :class:`PushNetModule`; all float32)."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown Push-Net variant {variant!r}")
    memory = variant != "push_net_nomem"
    hidden = 80 if memory else 128
    widths = (1, 16, 16, 32, 32)
    shapes: dict[str, tuple[int, ...]] = {}
    for i in range(4):
        shapes[f"cnn.conv{i + 1}.0.weight"] = (widths[i + 1], widths[i], 3, 3)
        shapes[f"cnn.conv{i + 1}.0.bias"] = (widths[i + 1],)
    shapes.update({"linear_act.weight": (20, 4), "linear_act.bias": (20,),
                   "linear_act_img_curr.weight": (hidden, 148), "linear_act_img_curr.bias": (hidden,),
                   "linear_img_img.weight": (3, 128), "linear_img_img.bias": (3,)})
    if memory:
        shapes.update({"lstm.weight_ih_l0": (320, 80), "lstm.weight_hh_l0": (320, 80),
                       "lstm.bias_ih_l0": (320,), "lstm.bias_hh_l0": (320,),
                       "linear_fnext_out.weight": (128, 80), "linear_fnext_out.bias": (128,),
                       "linear_com_out.weight": (2, 80), "linear_com_out.bias": (2,)})
    return shapes


class _Encoder(nn.Module):
    """Four 3 x 3 convolutions (padding 2) with ReLU and 3 x 3 max pooling: (B, 1, 106, 128) -> (B, 128)."""

    def __init__(self):
        super().__init__()
        widths = (1, 16, 16, 32, 32)
        for i in range(4):
            setattr(self, f"conv{i + 1}", nn.Sequential(nn.Conv2d(widths[i], widths[i + 1], 3, 1, 2), nn.ReLU(),
                                                        nn.MaxPool2d(3)))

    def forward(self, x):
        for i in range(4):
            x = getattr(self, f"conv{i + 1}")(x)
        return x.flatten(1)


class PushNetModule(nn.Module):
    """One of the three variants; parameter names match the published checkpoints."""

    def __init__(self, variant: str = "push_net"):
        super().__init__()
        if variant not in VARIANTS:
            raise ValueError(f"unknown Push-Net variant {variant!r}")
        self.variant = variant
        self.memory = variant != "push_net_nomem"
        hidden = 80 if self.memory else 128
        self.cnn = _Encoder()
        self.linear_act = nn.Linear(4, 20)
        self.linear_act_img_curr = nn.Linear(148, hidden)
        self.linear_img_img = nn.Linear(128, 3)
        if self.memory:
            self.lstm = nn.LSTM(80, 80, 1, batch_first=True)
            self.linear_fnext_out = nn.Linear(80, 128)
            self.linear_com_out = nn.Linear(80, 2)
        self.register_buffer("action_scale", torch.tensor(ACTION_SCALE), persistent=False)

    def forward(self, current, goal, actions, state=None):
        """Score N actions.

        Args:
            current, goal: (1, 1, 106, 128) masks in [0, 1].
            actions: (N, 4) pixels.
            state: (h, c), each (1, 1, 80), or None for a new object.
        Returns:
            sim (N, 3), com (N, 2) or None, and the per-candidate next state (h, c) each (1, N, 80) or None.
        """
        n = actions.shape[0]
        feats = self.cnn(torch.cat([current, goal], dim=0))
        f1, fg = feats[:1].expand(n, -1), feats[1:2]
        fa = self.linear_act(actions / self.action_scale)
        x = self.linear_act_img_curr(torch.cat([f1, fa], dim=1))
        if not self.memory:
            return torch.sigmoid(self.linear_img_img((x - fg).abs())), None, None
        if state is None:
            h0 = x.new_zeros(1, n, 80)
            c0 = x.new_zeros(1, n, 80)
        else:
            h0, c0 = (s.expand(1, n, 80).contiguous() for s in state)
        out, (h, c) = self.lstm(x.unsqueeze(1), (h0, c0))
        hid = out[:, 0]
        fnext = self.linear_fnext_out(hid)
        sim = torch.sigmoid(self.linear_img_img((fnext - fg).abs()))
        com = torch.sigmoid(self.linear_com_out(hid)) if self.variant == "push_net" else None
        return sim, com, (h, c)


def sequence_forward(net: PushNetModule, masks, actions, targets):
    """Training forward pass over whole push sequences.

    Args:
        masks: (B, T, 106, 128) current masks in [0, 1].
        actions: (B, T, 4) executed pixel actions.
        targets: (B, T, K, 106, 128) K target masks per step.
    Returns:
        sim (B, T, K, 3) and com (B, T, 2) (None for the variants without COM). The LSTM state
        runs along each sequence, starting at zero.
    """
    b, t = masks.shape[:2]
    k = targets.shape[2]
    f1 = net.cnn(masks.reshape(b * t, 1, *masks.shape[2:])).reshape(b, t, -1)
    fg = net.cnn(targets.reshape(b * t * k, 1, *targets.shape[3:])).reshape(b, t, k, -1)
    fa = net.linear_act(actions / net.action_scale)
    x = net.linear_act_img_curr(torch.cat([f1, fa], dim=2))
    if net.memory:
        h, _ = net.lstm(x)
        fnext = net.linear_fnext_out(h)
        com = torch.sigmoid(net.linear_com_out(h)) if net.variant == "push_net" else None
    else:
        fnext, com = x, None
    sim = torch.sigmoid(net.linear_img_img((fnext.unsqueeze(2) - fg).abs()))
    return sim, com
