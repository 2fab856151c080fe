"""Hidden grading specs, one file per lesson (``<lesson id>.py``), loaded by autograder.spec.

They live here, not in ``solutions/``, so that nbgrader never releases them, and the
sandbox never mounts this folder: student code cannot read the hidden inputs' seeds.
"""
