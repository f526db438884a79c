"""The runner's outer law compiled with numba, a mirror of offboard/control function by function
and bit-identical to it (tests/hostile/test_compiled_law.py): the three methods with every barrier
form and corridor, [compensation] (predictor, observer, velocity filter, lag inversion, rate
feed-forward) and the [latency] aware law (law.py: the runner's entry points and warm-up;
outer.py, compensation.py, latency.py: the laws; trajectory.py: the references sampled compiled;
setpoint.py: the setpoint's quaternion and thrust; layout.py and pack.py: the parameter vector;
jit.py, pymath.py, linalg.py: numba's settings and CPython's float semantics; cache.py: the
on-disk cache kept in step with the sources). sim/kernel flies the same law in its batches.
Nothing is imported here: numba loads only when a command flies the compiled law."""
