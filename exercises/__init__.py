"""Classroom exercises for the waypoint pipeline of hybrid imitation learning (SPHINX).

Each module ``exercises/<name>.py`` holds one function with a ``YOUR CODE HERE`` box. Fill it in,
then check it against the library's reference::

    python -m sphinx_lab.exercises check <name>

The solutions are in ``exercises/solutions/`` (instructors: see ``docs/teaching.md``).
"""
