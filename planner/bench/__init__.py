"""The view-planning test bench: episodes to outcome tables, the policies it compares, the
benchmark's grasp scoring and metrics, sweeps and tuning on outcome tables, figures, the demo and
their CLI commands.

It sits on the planning library (`planner`), which never imports it back.
"""
