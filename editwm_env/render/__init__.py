"""What a person or a planner sees: the camera ray caster, the top-down view, the episode recorder."""
