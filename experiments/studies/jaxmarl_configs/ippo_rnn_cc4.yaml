# JaxMARL's baselines/IPPO/ippo_rnn.py on CC4: the file's own defaults
# (config/ippo_rnn_jaxrobotarium.yaml at JaxMARL c793d09) with the environment's name and config,
# the rollout length and the budget changed for CC4 (TOTAL_TIMESTEPS: set per run, see RESULTS.md).
"LR": 5e-4
"NUM_ENVS": 16
"NUM_STEPS": 128
"HIDDEN_SIZE": 128
"TOTAL_TIMESTEPS": 1e6
"UPDATE_EPOCHS": 4
"NUM_MINIBATCHES": 2
"GAMMA": 0.99
"GAE_LAMBDA": 0.95
"CLIP_EPS": 0.3
"SCALE_CLIP_EPS": False
"ENT_COEF": 0.01
"VF_COEF": 1.0
"MAX_GRAD_NORM": 0.5
"ACTIVATION": "tanh"
"ANNEAL_LR": True
"SEED": 0
"NUM_SEEDS": 1

"ENV_NAME": "CC4"
"ENV_KWARGS": {}

# evaluate (the file's own greedy test rollouts during training)
"TEST_DURING_TRAINING": False
"TEST_INTERVAL": 0.05
"TEST_NUM_STEPS": 128
"NUM_TEST_ENVS": 8

# WandB Params
"WANDB_MODE": "disabled"
"ENTITY": ""
"PROJECT": ""
