"""The processes of the stack: each module is a thin shell around blimp_core, run as `python -m apps.<name>`."""
