"""The latent observation: the ONNX observer of ``softsense export``, run by ONNX Runtime.

The exported graph (``observer.onnx``) takes the raw readings of the tau placed sensors,
input ``readings`` (batch, tau, 2 d) float32, normalisation baked in, and gives the latent
mean as output ``latent`` (batch, latent) -- the state the closed loop of
``softsense control`` feeds its controller. Running the file needs no softsense import (and
no torch), only onnxruntime, an optional dependency (the ``export`` extra).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: The graph's input and the output the environment reads (`softsense.experiments.export`).
INPUT, OUTPUT = "readings", "latent"


class OnnxObserver:
    """``observer(readings (B, tau, 2 d) float32) -> (B, latent) float32`` from an ONNX file.

    Raises ``ImportError`` when onnxruntime is missing, and a one-line ``ValueError`` when the
    file cannot be loaded, has no ``readings`` input or ``latent`` output, or expects another
    number of sensors or channels than ``tau`` and ``channels``."""

    def __init__(self, path: str | Path, tau: int, channels: int) -> None:
        try:
            import onnxruntime as ort
        except ImportError:
            raise ImportError(
                "observation='latent' runs the ONNX observer with onnxruntime: "
                "pip install 'softsense[export]' (or onnxruntime)"
            ) from None
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"observer {path} is not a file (observer.onnx of softsense export)")
        options = ort.SessionOptions()
        options.log_severity_level = 3  # errors only: no graph-optimiser chatter per env
        # One thread: the graph is small (one control step's tau x 2 d readings), and ONNX
        # Runtime's default pool (a thread per core, spinning after each run) competed with
        # the simulation: on the 2-core box, busy, it took 3.9 ms median per inference
        # against 0.26 ms on one thread, and the env step after it 133 ms against 80 ms
        # (biped2d, interleaved; benchmarks/bench_env.py, docs/benchmarks.md).
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(
                str(path), options, providers=["CPUExecutionProvider"]
            )
        except Exception as e:  # onnxruntime raises its own exception types
            message = " ".join(str(e).split())
            raise ValueError(f"observer {path} cannot be loaded: {message[:200]}") from None
        inputs = {i.name: i for i in self.session.get_inputs()}
        outputs = [o.name for o in self.session.get_outputs()]
        if INPUT not in inputs or OUTPUT not in outputs:
            raise ValueError(
                f"observer {path} must have an input {INPUT!r} and an output {OUTPUT!r} (export "
                f"with the latent output); it has inputs {sorted(inputs)}, outputs {outputs}"
            )
        shape = inputs[INPUT].shape
        want = [tau, channels]
        if len(shape) != 3 or any(isinstance(s, int) and s != w for s, w in zip(shape[1:], want)):
            raise ValueError(
                f"observer {path} reads readings of shape {shape}, the environment gives "
                f"(batch, {tau}, {channels}): tau = {tau} sensors of {channels} channels"
            )
        self.tau, self.channels = tau, channels
        self.latent = int(self(np.zeros((1, tau, channels), np.float32)).shape[-1])

    def __call__(self, readings: np.ndarray) -> np.ndarray:
        """(B, tau, 2 d) raw readings (strain, strain rate in 1/s) -> (B, latent) float32."""
        x = np.ascontiguousarray(readings, np.float32)
        (z,) = self.session.run([OUTPUT], {INPUT: x})
        return np.asarray(z, np.float32).reshape(len(x), -1)
