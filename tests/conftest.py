import os

# Lessons and helpers read this; tests always use the small budgets.
os.environ.setdefault("RLCOURSE_FAST", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
