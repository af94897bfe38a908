"""MuJoCo locomotion (issue 4, in progress): SAC behaviour policies trained by us (``behavior``) and an
SB3-free loader of the committed actors (``policy``). Not yet registered as a suite: no entry point.
"""
