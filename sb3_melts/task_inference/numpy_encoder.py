"""A numpy mirror of the context and task encoders, for inferring z while acting (a few windows at a time, on CPU).

At batch 1 PyTorch's GRU spends most of its time in per-call and per-step dispatch, not in arithmetic: over one
window of 16 rows at width 128 it takes about 0.4 ms on these cores, most of SB3's whole SAC env step. The same
recurrence in numpy takes about half of that: the input projection of all rows in one matmul, the r and z biases
summed once, every intermediate written into buffers made once per call, and no recurrent matmul for the first
row (h_0 = 0). The mirror holds numpy views of the torch parameters (no copies), so it never acts on stale weights.
"""

from __future__ import annotations

import numpy as np
import torch as th
from scipy.special import expit

from sb3_melts.task_inference.encoders import ContextEncoder, TaskEncoder


class NumpyTaskEncoder:
    """
    ``mu, log_var = TaskEncoder(ContextEncoder(window, mask))`` in numpy float32, for CPU parameters.

    :param context_encoder: the GRU context encoder to mirror
    :param task_encoder: the posterior heads to mirror
    """

    def __init__(self, context_encoder: ContextEncoder, task_encoder: TaskEncoder) -> None:
        self.context_encoder = context_encoder
        self.task_encoder = task_encoder
        gru = context_encoder.gru
        if gru.num_layers != 1 or gru.bidirectional or not gru.bias:
            raise ValueError("NumpyTaskEncoder mirrors a one-layer unidirectional GRU with biases")
        self._params = (
            gru.weight_ih_l0,
            gru.weight_hh_l0,
            gru.bias_ih_l0,
            gru.bias_hh_l0,
            task_encoder.mu.weight,
            task_encoder.mu.bias,
            task_encoder.log_var.weight,
            task_encoder.log_var.bias,
        )
        self._key: tuple | None = None

    @staticmethod
    def supports(device: th.device) -> bool:
        """Whether the mirror can serve parameters on ``device`` (CPU only: elsewhere torch is the fast path)."""
        return th.device(device).type == "cpu"

    def _refresh(self) -> None:
        # numpy views share the parameters' memory, so optimizer steps, load_state_dict and p.data.copy_() are seen
        # as they happen; only a parameter whose storage is replaced (p.data = ...) needs new views
        key = tuple(p.data_ptr() for p in self._params)
        if key == self._key:
            return
        w_ih, w_hh, b_ih, b_hh, w_mu, b_mu, w_lv, b_lv = (p.detach().numpy() for p in self._params)
        if w_ih.dtype != np.float32:
            raise TypeError(f"NumpyTaskEncoder mirrors float32 parameters, got {w_ih.dtype}")
        # the state is held as columns (hidden, batch) so that every matmul uses the weights as stored: a
        # transposed view sends OpenBLAS down a slow path from batch 4 on
        self._w_ih, self._w_hh = w_ih, w_hh
        self._b_ih, self._b_hh = b_ih[:, None], b_hh[:, None]
        self._heads = ((w_mu, b_mu[:, None]), (w_lv, b_lv[:, None]))
        self._hidden = w_hh.shape[1]
        self._key = key

    def _work(self, batch: int) -> tuple[np.ndarray, ...]:
        # fresh per call (about 1 us): buffers kept on the object would be shared by threads acting at once
        h = self._hidden
        return (
            np.empty((h, batch), np.float32),  # h
            np.empty((3 * h, batch), np.float32),  # W_hh h
            np.empty((2 * h, batch), np.float32),  # r, z
            np.empty((h, batch), np.float32),  # candidate n
            np.empty((h, batch), np.float32),  # h - n
        )

    def encode(self, windows: np.ndarray, masks: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """
        :param windows: (B, T, row_dim) float32 windows, oldest row first
        :param masks: (B, T) 1 for real rows, or None
        :return: mu and log_var, each (B, latent_dim)
        """
        self._refresh()
        windows = np.asarray(windows, dtype=np.float32)
        row_dim = self.context_encoder.row_dim
        if windows.ndim != 3 or windows.shape[-1] != row_dim or windows.shape[1] < 1:
            raise ValueError(f"windows must have shape (B, T >= 1, {row_dim}), got {tuple(windows.shape)}")
        if masks is not None:
            masks = np.asarray(masks, dtype=np.float32)
            if masks.shape != windows.shape[:2]:
                raise ValueError(f"masks must have shape {windows.shape[:2]} to match the windows, got {masks.shape}")
            windows = windows * masks[..., None]
        batch, length, row_dim = windows.shape
        h = self._hidden
        two = 2 * h
        # the input side of every row in one matmul, then one contiguous (3h, batch) block per step; the r and z
        # gates take b_ih + b_hh, the candidate b_in only (b_hn sits inside the reset product)
        rows = windows.transpose(1, 0, 2).reshape(length * batch, row_dim)
        inputs = self._w_ih @ rows.T
        inputs += self._b_ih
        inputs[:two] += self._b_hh[:two]
        inputs = np.ascontiguousarray(inputs.reshape(3 * h, length, batch).transpose(1, 0, 2))
        b_hn = self._b_hh[two:]
        hidden, gates, rz, cand, diff = self._work(batch)
        # the first step starts from h = 0, so W_hh h = 0: h_1 = (1 - z) * tanh(x_n + r * b_hn)
        first = inputs[0]
        expit(first[:two], out=rz)
        np.multiply(rz[:h], b_hn, out=cand)
        cand += first[two:]
        np.tanh(cand, out=cand)
        np.multiply(rz[h:], cand, out=diff)
        np.subtract(cand, diff, out=hidden)
        for step in inputs[1:]:
            np.matmul(self._w_hh, hidden, out=gates)
            np.add(step[:two], gates[:two], out=rz)
            expit(rz, out=rz)
            np.add(gates[two:], b_hn, out=cand)
            cand *= rz[:h]
            cand += step[two:]
            np.tanh(cand, out=cand)
            # h' = (1 - z) * n + z * h = n + z * (h - n)
            np.subtract(hidden, cand, out=diff)
            diff *= rz[h:]
            np.add(cand, diff, out=hidden)
        features = np.maximum(hidden, 0.0)
        (w_mu, b_mu), (w_lv, b_lv) = self._heads
        return (w_mu @ features + b_mu).T, (w_lv @ features + b_lv).T
