"""DeepVO's recurrent convolutional network (Wang, Clark, Wen, Trigoni, ICRA 2017).

- The CNN of Table I: Conv1 7x7/2 64 ch, Conv2 5x5/2 128, Conv3 5x5/2 256, Conv3_1 3x3/1 256, Conv4 3x3/2
  512, Conv4_1 3x3/1 512, Conv5 3x3/2 512, Conv5_1 3x3/1 512, Conv6 3x3/2 1024 (paddings 3, 2, 2, 1, ...),
  each followed by batch norm (as the public re-implementations, e.g. ChiWeiHsiao/DeepVO-pytorch, do) and a
  ReLU, except Conv6 (the paper: "ReLU ... following each layer except Conv6"). Its input is two consecutive
  frames stacked into 6 channels, each with the training set's mean RGB subtracted (a buffer of the model,
  so the checkpoint carries it).
- Two LSTM layers (1000 hidden units each in the paper) over the flattened Conv6 features of every step.
- A linear head: the 6-DoF relative pose ``[tx, ty, tz, rx, ry, rz]`` of frame t+1 in frame t at every step
  (metres, and the Euler angles of :func:`integrations.sc_depth.model.geometry.euler2mat`, radians).

``width`` multiplies every layer's channel count (and, unless ``hidden`` is given, the LSTM's hidden size),
so that the network trains on a CPU; ``width=1`` is the paper's network.

Dropout (the paper trains "using ... dropout"): on the CNN features, between the LSTM layers and on the
LSTM output, with one probability (DeepVO-pytorch drops at the same three places).
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["TABLE_I", "DeepVO", "conv_channels", "load_weights"]

#: (name, kernel, stride, padding, channels) of the paper's Table I.
TABLE_I = (
    ("conv1", 7, 2, 3, 64), ("conv2", 5, 2, 2, 128), ("conv3", 5, 2, 2, 256), ("conv3_1", 3, 1, 1, 256),
    ("conv4", 3, 2, 1, 512), ("conv4_1", 3, 1, 1, 512), ("conv5", 3, 2, 1, 512), ("conv5_1", 3, 1, 1, 512),
    ("conv6", 3, 2, 1, 1024),
)


def conv_channels(width: float) -> list[int]:
    """The nine layers' channel counts at ``width`` (rounded, at least 1)."""
    if not width > 0:
        raise ValueError(f"width must be > 0, got {width}")
    return [max(1, round(c * width)) for *_, c in TABLE_I]


def _feature_size(size: tuple[int, int]) -> tuple[int, int]:
    """Conv6's spatial size for an input of ``size``: every stride-2 layer maps n to ceil(n / 2)."""
    h, w = size
    for _, k, s, p, _ in TABLE_I:
        h, w = (h + 2 * p - k) // s + 1, (w + 2 * p - k) // s + 1
    return h, w


class DeepVO(nn.Module):
    """The RCNN: pairs of frames -> CNN features -> 2 LSTM layers -> a 6-DoF pose per step.

    Args:
        size: (H, W) of the frames (the LSTM's input size depends on it).
        width: channel multiplier of every CNN layer (1: Table I).
        hidden: LSTM hidden units per layer; None: ``round(1000 * width)``.
        dropout: dropout probability (CNN features, between and after the LSTM layers).
        mean_rgb: (3,) the training set's mean colour in [0, 1], subtracted from every frame.
        mean_pose: (6,) the training labels' mean relative pose: the head's initial bias (None: zero), so the
            untrained network predicts the mean motion (see ``_init``).

    Shape:
        - frames: (B, T, 3, H, W) float in [0, 1], T >= 2 consecutive frames.
        - output: ((B, T - 1, 6) relative poses, the LSTM state ``(h, c)``, each (2, B, hidden)).

    Example:
        >>> net = DeepVO((64, 224), width=0.125)
        >>> poses, state = net(torch.rand(2, 5, 3, 64, 224))
        >>> poses.shape, state[0].shape
        (torch.Size([2, 4, 6]), torch.Size([2, 2, 125]))
    """

    def __init__(self, size: tuple[int, int], width: float = 1.0, hidden: int | None = None, dropout: float = 0.5,
                 mean_rgb: Tensor | None = None, mean_pose: Tensor | None = None) -> None:
        super().__init__()
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        self.size, self.width = (int(size[0]), int(size[1])), float(width)
        self.hidden = int(hidden) if hidden is not None else max(1, round(1000 * width))
        if self.hidden < 1:
            raise ValueError(f"hidden must be >= 1, got {hidden}")
        layers: list[nn.Module] = []
        c_in = 6
        for (name, k, s, p, _), c in zip(TABLE_I, conv_channels(width)):
            block = [nn.Conv2d(c_in, c, k, s, p, bias=False), nn.BatchNorm2d(c)]
            if name != "conv6":  # Table I: a ReLU after every layer except Conv6
                block.append(nn.ReLU(inplace=True))
            layers.append(nn.Sequential(*block))
            c_in = c
        self.cnn = nn.Sequential(*layers)
        fh, fw = _feature_size(self.size)
        self.feature_dim = c_in * fh * fw
        self.drop = nn.Dropout(dropout)
        self.lstm = nn.LSTM(self.feature_dim, self.hidden, num_layers=2, batch_first=True, dropout=dropout)
        self.head = nn.Linear(self.hidden, 6)
        self.register_buffer("mean_rgb", torch.zeros(3) if mean_rgb is None else torch.as_tensor(mean_rgb).float())
        self._init(mean_pose)

    def _init(self, mean_pose: Tensor | None) -> None:
        """Kaiming convolutions, LSTM forget-gate biases 1, a small head starting at the mean pose.

        PyTorch's LSTM adds two biases (``bias_ih`` and ``bias_hh``), and both forget-gate parts are set to
        1, so the effective forget bias is 2 (DeepVO-pytorch sets 1 in total; DeepVO's paper says nothing).
        Kept so: every DeepVO number in docs/RESULTS.md was trained with it.

        The head's bias starts at the training labels' mean motion (about 1 m forward a frame here) and its
        weights at a tenth of PyTorch's default: with Adagrad at 0.001 (steps of about lr each) a zero bias
        takes ~1000 steps just to reach the mean speed, more than a CPU budget of a few hundred steps has.
        """
        for m in self.cnn.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
        for name, p in self.lstm.named_parameters():
            if name.startswith("bias"):
                n = p.shape[0] // 4
                with torch.no_grad():
                    p.zero_()
                    p[n:2 * n] = 1.0  # PyTorch's gate order: input, forget, cell, output
        with torch.no_grad():
            self.head.weight.mul_(0.1)
            self.head.bias.copy_(torch.zeros(6) if mean_pose is None else torch.as_tensor(mean_pose).float())

    def encode(self, frames: Tensor) -> Tensor:
        """(B, T, 3, H, W) frames -> (B, T - 1, feature_dim) features of the stacked pairs (t, t+1)."""
        b, t = frames.shape[:2]
        x = frames - self.mean_rgb.view(1, 1, 3, 1, 1)
        pairs = torch.cat([x[:, :-1], x[:, 1:]], dim=2).flatten(0, 1)  # (B (T-1), 6, H, W)
        return self.cnn(pairs).reshape(b, t - 1, -1)

    def forward(self, frames: Tensor, state: tuple[Tensor, Tensor] | None = None
                ) -> tuple[Tensor, tuple[Tensor, Tensor]]:
        if frames.ndim != 5 or frames.shape[2] != 3 or frames.shape[1] < 2:
            raise ValueError(f"DeepVO: frames must be (B, T >= 2, 3, H, W), got {tuple(frames.shape)}")
        if tuple(frames.shape[-2:]) != self.size:
            raise ValueError(f"DeepVO: frames are {frames.shape[-2]}x{frames.shape[-1]}, the network was built for "
                             f"{self.size[0]}x{self.size[1]}")
        out, state = self.lstm(self.drop(self.encode(frames)), state)
        return self.head(self.drop(out)), state


def load_weights(net: DeepVO, path: str) -> list[str]:
    """Load a local state_dict (e.g. FlowNet-initialised CNN weights renamed to ours) into ``net``.

    Entries are matched by name and shape; a file may hold only the CNN (``cnn.*``). The mean RGB stays
    the training set's. Returns the names loaded. Nothing is ever downloaded.

    Raises:
        ValueError: naming the file when it is not a state_dict or matches no weight of ``net`` (the
            BatchNorm counters and the output head, which match at any width, do not count).
    """
    from ..sc_depth.runfiles import read_checkpoint

    state = read_checkpoint(path, ())
    if "model" in state and isinstance(state["model"], dict):  # a DeepVO checkpoint of ours
        state = state["model"]
    own = net.state_dict()
    picked = {k: v for k, v in state.items()
              if k in own and k != "mean_rgb" and isinstance(v, Tensor) and v.shape == own[k].shape}
    # counters and the output bias match any width; alone they are not weights worth loading (the head's
    # bias would also replace the mean-pose initialisation with another run's)
    other = [k for k, v in state.items() if k.startswith("cnn.") and k in own and isinstance(v, Tensor)
             and v.shape != own[k].shape]
    if other:  # the LSTM's recurrent weights and the head could still match: refuse the whole file
        k = other[0]
        raise ValueError(f"--pretrained {path}: {k} is {tuple(state[k].shape)} in the file but {tuple(own[k].shape)} "
                         f"here: a network of another --width")
    if not [k for k in picked if not k.endswith("num_batches_tracked") and not k.startswith("head.")]:
        raise ValueError(f"--pretrained {path}: no entry matches a DeepVO parameter by name and shape "
                         f"(expected names like cnn.0.0.weight {tuple(own['cnn.0.0.weight'].shape)})")
    net.load_state_dict(picked, strict=False)
    return sorted(picked)
