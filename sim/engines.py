"""The engines a batch flies with (sim.batch.fly_batch), named here without importing numpy or
numba so that a command line can offer them as choices before it loads either."""

ENGINES = ("reference", "kernel", "auto")  # auto: the compiled kernel where it can, else the reference
