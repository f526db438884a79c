"""The pure control core: the paper's laws, on plain floats and the standard library only (on
3-vectors numpy's per-call overhead costs about ten times the arithmetic; see `linalg`).

- `barrier`: the position-bound transform xi, H, dH/dt, inverse (errata 1, 2)
- `position`: adaptive backstepping (Methods 1, 2), PD (Method 3), disturbance estimate
- `thrust_attitude`: thrust vector + yaw -> (U1, R_d) with the tilt limit
- `attitude`: the inner adaptive attitude law on SO(3) (erratum 3)
- `outer_loop`: one outer step composed from the above
No I/O, no sleeping, no printing.
"""
