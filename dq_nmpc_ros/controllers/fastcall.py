"""Zero-copy calls of CasADi functions on numpy arrays (``Function.buffer``).

A normal call converts every numpy argument to a CasADi DM and every result
back, about 25-50 µs per argument: more than the compiled linearization itself.
A :class:`BufferedFunction` owns one float64 array per input and output (the
nonzeros, column-major), bound once; a call only triggers the evaluation.
Arrays can be shared between functions (the linearization's outputs are the
QP's inputs), so the data never leaves memory that numpy and CasADi both see.
"""

import numpy as np


class BufferedFunction:
    """A casadi.Function with persistent numpy input/output arrays."""

    def __init__(self, function, shared_inputs=None, rebind_results=True):
        """Bind ``function``'s inputs (``shared_inputs`` by name, else new) and outputs.

        ``rebind_results``: bind the result arrays again before every call (needed for
        conic solvers, which drop them after an evaluation in CasADi 3.8; 7 µs for 12
        outputs). Compiled (external) and SX functions keep them: pass False.
        """
        self.function = function
        self._rebind = rebind_results
        self._buffer, self._trigger = function.buffer()
        shared_inputs = shared_inputs or {}
        self.inputs = {}
        self.outputs = {}
        for i, name in enumerate(function.name_in()):
            array = shared_inputs.get(name)
            if array is None:
                array = np.zeros(function.nnz_in(i))
            elif array.size != function.nnz_in(i) or array.dtype != np.float64:
                raise ValueError(f'shared input {name!r} has {array.size} float64 entries, '
                                 f'{function.name()} expects {function.nnz_in(i)}')
            self.inputs[name] = array
            self._buffer.set_arg(i, memoryview(array))
        self._bound = False
        self._result_views = []
        for i, name in enumerate(function.name_out()):
            array = np.zeros(function.nnz_out(i))
            self.outputs[name] = array
            self._result_views.append(memoryview(array))

    def __call__(self):
        """Evaluate on the current input arrays; results land in ``outputs``.

        Raises RuntimeError where CasADi does (e.g. a QP with lower > upper bounds).
        """
        if self._rebind or not self._bound:
            for i, view in enumerate(self._result_views):
                self._buffer.set_res(i, view)
            self._bound = True
        self._trigger()
        return self.outputs

    def stats(self):
        """The evaluation statistics of the last call (solver status, iterations...)."""
        return self._buffer.stats()
