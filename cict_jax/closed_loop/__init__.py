"""Closed-loop driving in the built-in world: episodes, scores, and their videos and report."""
