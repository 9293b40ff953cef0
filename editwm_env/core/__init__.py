"""The geometry and kinematics every other part builds on: frames, scene boxes, lane map, tracker, candidates."""
