"""Test FMU for the error shim: y = gain * t; fails on request."""

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real


class ShimSlave(Fmi2Slave):
    """Integrates y' = gain; gain < 0 is rejected, fail_mode == 1 raises at t >= 0.5."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.gain = 1.0
        self.fail_mode = 0
        self.y = 0.0
        fixed = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
        self.register_variable(Real("gain", **fixed))
        self.register_variable(Integer("fail_mode", **fixed))
        self.register_variable(Real("y", causality=Fmi2Causality.output, initial=Fmi2Initial.exact))

    def exit_initialization_mode(self):
        if self.gain < 0:
            raise ValueError(f"parameter 'gain' must be >= 0 (100% sure), got {self.gain}")

    def do_step(self, current_time, step_size):
        if self.fail_mode == 1 and current_time >= 0.5:
            raise RuntimeError(f"step failure requested by 'fail_mode' at t={current_time:g}")
        self.y += self.gain * step_size
        return True
