"""What every command shares at its edges (`offboard ...`, `python -m sim ...`).

`errors`: expected failures as one line on stderr and an exit code, never a traceback;
`options`: numeric command-line options with their ranges; `output_paths`: output files and
directories checked before anything runs and written atomically; `progress`: the progress
display on stderr.
"""
