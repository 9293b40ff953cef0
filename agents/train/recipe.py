"""The recipe ``agents.train.pipeline`` runs: the budgets per preset (the shipped ``checkpoints/default`` are the
``default`` preset's), the scenarios, the stages and their groups, and the agents the evaluations compare
(docs/DESIGN.md, section 6)."""

# per preset: the budgets used for the shipped checkpoints (default) and for the fast end-to-end run (debug)
SETTINGS = {
    # debug: every stage on real data in seconds; stage 4 runs the world model on all 96 candidates of each scene
    # (most of the debug pipeline's time), so it adapts on 8 fit and 5 val scenes
    "debug": {"encoder_steps": 30, "encoder_stop_after": 0, "normal_epochs": 3, "editwm_epochs": 2,
              "nofuture_epochs": 2, "nofuture_max_scenes": 0, "adapt_epochs": 2, "adapt_max_scenes": 8,
              "adapt_max_val_scenes": 5, "closed_loop_seeds": 1, "eval_max_scenes": 0, "dagger_rounds": 0},
    # the default encoder is the 4000-step schedule stopped at 900 steps (val PSNR 33.0 dB; 25.9 for the mean
    # image): a time box on 2 cores, recorded here so that the pipeline reproduces the shipped encoder
    # stage-4 scorer adaptation runs the world model on all 96 candidates of every scene (~0.1 s a scene on 2
    # cores), so the default adapts on a fixed 3000-scene subset of the fitting split
    "default": {"encoder_steps": 4000, "encoder_stop_after": 900, "normal_epochs": 8, "editwm_epochs": 10,
                "nofuture_epochs": 2, "nofuture_max_scenes": 0, "adapt_epochs": 2, "adapt_max_scenes": 3000,
                "adapt_max_val_scenes": 500, "closed_loop_seeds": 20, "eval_max_scenes": 0, "dagger_rounds": 3,
                "adapt_weights": "future"},
    "paper": {"encoder_steps": 20000, "encoder_stop_after": 0, "normal_epochs": 30, "editwm_epochs": 10,
              "nofuture_epochs": 10, "nofuture_max_scenes": 0, "adapt_epochs": 10, "adapt_max_scenes": 0,
              "closed_loop_seeds": 20, "eval_max_scenes": 0, "dagger_rounds": 3, "adapt_weights": "future"},
}

# the scenarios the shipped checkpoints were collected on and evaluated in (the registry has more: cut_in,
# sudden_brake, intersection, roundabout; --scenarios all trains and evaluates on every registered one)
RECIPE_SCENARIOS = "highway,merge,two_way"

GROUPS = {
    "data": ["collect"],
    "encoder": ["encoder"],
    "world_model": ["normal", "calibrate", "editwm"],
    "scorer": ["scorer_nofuture", "scorer_normal", "scorer_editwm"],
    "eval": ["wm_eval", "open_loop", "closed_loop", "compare"],
}
ORDER = [s for g in GROUPS.values() for s in g]
# the evaluations build on the training stages and, besides, on these evaluations' results (the pipeline's upstream)
EVAL_INPUTS = {"compare": ("closed_loop",)}
CLOSED_LOOP_AGENTS = "expert,nofuture,normal_only,editwm,constant_velocity,oracle"
COMPARE_AGENTS = ("editwm", "normal_only", "nofuture", "constant_velocity", "oracle", "expert")
COMPARE_PAIRS = ("editwm-normal_only", "editwm-nofuture", "normal_only-nofuture")
