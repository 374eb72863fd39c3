"""GIST frames/s and qHebb predict + learn/s at the paper's sizes, on one core.

    python benchmarks/hebbian.py

Baselines, run interleaved in the same process:

- GIST: the textbook way, every one of the 32 filters applied at the full 160²
  resolution with numpy's double-precision FFT and block means by reshaping.
- qHebb: eq. 2 applied to the whole dense 56 × 14,350 linkage matrix in float64,
  ``C = ((1 − γ)·C^q + γ·(y xᵀ)^q)^{1/q}``, and ``y = C x``.

Goals: ≥ 500 GIST frames/s; ≥ 2,000 predict + learn/s (the paper needed 15 frames/s).

The pallet-pose front end is timed the same way: its coding per frame beside GIST's,
and the learner at its size (56 × 327,687, 81 non-zero inputs, q = 1) beside eq. 2 on
the dense matrix.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core: no BLAS helper threads

import numpy as np
from _timing import pin_one_core, rates

from forkctl import KNOWN, Command, TopViewCamera, Twist
from forkctl.learning import (
    ChannelEncodedFeatures,
    CommandChannels,
    GistFeatures,
    JointChannelFeatures,
    PalletPoseFeatures,
    QHebb,
)
from forkctl.world import START_POSE


class TextbookGist:
    """The same filters, each applied at full resolution in float64 (the baseline)."""

    def __init__(self, gist: GistFeatures) -> None:
        side = gist.resolution
        fy, fx = np.fft.fftfreq(side)[:, None], np.fft.fftfreq(side)[None, :]
        radius, angle = np.hypot(fx, fy), np.arctan2(fy, fx)
        self.filters = []
        for scale in range(gist.scales):
            f0 = gist.peak_frequency / 2 / 2**scale  # the same physical frequencies
            radial = np.exp(
                -(np.log2(np.maximum(radius, 1e-9) / f0) ** 2) / (2 * gist.bandwidth**2)
            )
            radial[0, 0] = 0
            for k in range(gist.orientations):
                diff = np.angle(np.exp(1j * (angle - math.pi * k / gist.orientations)))
                self.filters.append(
                    radial * np.exp(-(diff**2) / (2 * (math.pi / gist.orientations) ** 2))
                )
        self.grid = gist.grid

    def __call__(self, image: np.ndarray) -> np.ndarray:
        gray = image.mean(axis=-1)
        gray = (gray - gray.mean()) / (gray.std() + 1e-6)
        spectrum = np.fft.fft2(gray)
        cells = gray.shape[0] // self.grid
        out = []
        for g in self.filters:
            energy = np.abs(np.fft.ifft2(g * spectrum)) ** 2
            out.append(energy.reshape(self.grid, cells, self.grid, cells).mean(axis=(1, 3)))
        return np.concatenate(out).ravel()


def main() -> None:
    pin_one_core()
    camera = TopViewCamera()
    images = [camera.render(START_POSE, s.pallet_pose) for s in KNOWN[::6]]
    gist, textbook = GistFeatures(), TextbookGist(GistFeatures())

    def per_frame(step, n):
        """A batch for ``rates``: ``step`` on ``n`` frames, cycling through the images."""

        def batch():
            for k in range(n):
                step(images[k % len(images)])
            return n

        return batch

    result = rates({"forkctl": per_frame(gist, 200), "textbook": per_frame(textbook, 20)})
    print("GIST (4 scales × 8 orientations × 8 × 8 = 2048) at 160², frames/s on one core")
    print(
        f"  forkctl {result['forkctl']:8,.0f}   textbook {result['textbook']:8,.0f}   "
        f"{result['forkctl'] / result['textbook']:.1f}×"
    )

    features, outputs = ChannelEncodedFeatures(gist), CommandChannels()
    rng = np.random.default_rng(0)
    inputs = [features.encode(image, Twist(0.8, 0.1)) for image in images]
    targets = [outputs.encode(Command(rng.uniform(0, 1), rng.uniform(-1, 1))) for _ in images]
    report_learner(inputs, targets, features.size, outputs.size, gamma=0.02, q=2.0, batch=400)

    # The pallet-pose front end: features + joint coding, and the learner at its size.
    joint = JointChannelFeatures(PalletPoseFeatures())
    twist = Twist(0.8, 0.1)

    result = rates(
        {
            "pose": per_frame(lambda image: joint.encode(image, twist), 200),
            "gist": per_frame(lambda image: features.encode(image, twist), 100),
        }
    )
    print("Input coding per frame at 160², frames/s on one core")
    print(
        f"  pallet pose + joint channels {result['pose']:8,.0f}   GIST + channels "
        f"{result['gist']:8,.0f}   {result['pose'] / result['gist']:.1f}×"
    )
    pose_inputs = [joint.encode(image, twist) for image in images]
    report_learner(
        pose_inputs, targets, joint.size, outputs.size, gamma=1e-5, q=1.0, batch=2000, dense=5
    )


def report_learner(inputs, targets, n_inputs, n_outputs, gamma, q, batch, dense=10) -> None:
    """Print predict + learn/s of ``QHebb`` beside eq. 2 on the dense matrix, interleaved."""
    learner = QHebb(n_outputs, n_inputs, gamma=gamma, q=q)
    matrix = np.zeros((n_outputs, n_inputs))

    def ours(n=batch):
        for k in range(n):
            x, y = inputs[k % len(inputs)], targets[k % len(targets)]
            learner.predict(x)
            learner.learn(x, y)
        return n

    def dense_eq2(n=dense):
        nonlocal matrix
        for k in range(n):
            (xi, xv), (yi, yv) = inputs[k % len(inputs)], targets[k % len(targets)]
            x, y = np.zeros(n_inputs), np.zeros(n_outputs)
            x[xi], y[yi] = xv, yv
            matrix @ x
            if q == 1.0:  # eq. 2 needs no powers at q = 1
                matrix = (1 - gamma) * matrix + gamma * np.outer(y, x)
            elif q == 2.0:  # squares and sqrt: numpy's fast paths, a fair baseline
                matrix = np.sqrt((1 - gamma) * matrix**2 + gamma * np.outer(y, x) ** 2)
            else:
                matrix = ((1 - gamma) * matrix**q + gamma * np.outer(y, x) ** q) ** (1 / q)
        return n

    result = rates({"forkctl": ours, "dense": dense_eq2})
    print(
        f"qHebb predict + learn, {n_outputs} outputs × {n_inputs:,} inputs "
        f"({len(inputs[0][0]):,} non-zero), q = {q:g}, per second on one core"
    )
    print(
        f"  forkctl {result['forkctl']:8,.0f}   dense eq. 2 {result['dense']:8,.0f}   "
        f"{result['forkctl'] / result['dense']:.1f}×"
    )


if __name__ == "__main__":
    main()
