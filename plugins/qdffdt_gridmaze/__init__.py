"""What the grid-maze plugins share (Maze2D's ``qdffdt_maze``, AntMaze's ``qdffdt_antmaze``): the suite base
over gymnasium-robotics' maze maps (``base``) and the grid planner and waypoint controller behind their
behaviour policies (``planner``). A library, not a plugin: it registers nothing, and both plugins declare
it by importing it (one distribution ships all three; the ``[maze]`` extra installs what they need).
"""
