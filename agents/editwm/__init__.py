"""The EditWM planner: presets, frozen encoder, world model, scorer, planner core, agent, checkpoints."""
