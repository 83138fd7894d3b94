"""Loading ONNX models with onnxruntime, with errors that name the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray


class ModelError(ValueError):
    """A model file that is missing, damaged or of the wrong shape."""


def read_model_json(path: Path, missing_hint: str) -> Any:
    """A model folder's JSON file; :class:`ModelError` when missing (with the hint)
    or not valid JSON."""
    if not path.is_file():
        raise ModelError(f"{path} does not exist: {missing_hint}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ModelError(f"{path}: not valid JSON ({exc})") from exc


class OnnxModel:
    """An onnxruntime session with its input/output contract checked once.

    ``input_rank`` the rank the input must have; ``outputs`` the number of
    outputs expected (None: any).
    """

    def __init__(self, path: str | Path, input_rank: int = 4, outputs: int | None = None,
                 threads: int = 2):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise ModelError(f"model file {self.path} does not exist")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        # The detector alternates between two sessions; threads that spin-wait
        # after a run steal the cores from the other session (measured: the
        # stage-1 run took 2× as long with spinning on).
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(self.path), opts,
                                                providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise ModelError(f"model file {self.path} cannot be loaded as ONNX: "
                             f"{str(exc).splitlines()[0][:200]}") from exc
        ins = self.session.get_inputs()
        outs = self.session.get_outputs()
        if len(ins) != 1 or len(ins[0].shape) != input_rank:
            got = [list(i.shape) for i in ins]
            raise ModelError(f"model {self.path.name}: expected one input of rank {input_rank} "
                             f"([1,3,S,S]), got {got}")
        if outputs is not None and len(outs) != outputs:
            raise ModelError(f"model {self.path.name}: expected {outputs} outputs, got "
                             f"{len(outs)} ({[o.name for o in outs]})")
        self.input_name = ins[0].name
        self.input_shape = list(ins[0].shape)
        self.output_names = [o.name for o in outs]
        self.metadata: dict[str, Any] = dict(self.session.get_modelmeta().custom_metadata_map)

    @property
    def input_size(self) -> int | None:
        """Square input size S when fixed in the graph."""
        s = self.input_shape[-1]
        return int(s) if isinstance(s, int) else None

    def run(self, x: NDArray[np.float32]) -> list[NDArray[np.float32]]:
        return [np.asarray(o) for o in self.session.run(self.output_names,
                                                        {self.input_name: x})]
