# JaxMARL's baselines/MAPPO/mappo_rnn.py on CC4: the file's own defaults
# (config/mappo_homogenous_rnn_jaxrobotarium.yaml at JaxMARL c793d09) with the environment's name and
# config, the rollout length and the budget changed for CC4 (TOTAL_TIMESTEPS: set per run, see RESULTS.md).
"LR": 2e-3
"NUM_ENVS": 16
"NUM_STEPS": 128
"TOTAL_TIMESTEPS": 1e6
"HIDDEN_SIZE": 128
"UPDATE_EPOCHS": 4
"NUM_MINIBATCHES": 4
"GAMMA": 0.99
"GAE_LAMBDA": 0.95
"CLIP_EPS": 0.2
"SCALE_CLIP_EPS": False
"ENT_COEF": 0.01
"VF_COEF": 0.5
"MAX_GRAD_NORM": 0.5
"ACTIVATION": "tanh"
"SEED": 0
"NUM_SEEDS": 1
"ANNEAL_LR": True

"ENV_NAME": "CC4"
"ENV_KWARGS": {}

"TEST_DURING_TRAINING": False
"TEST_INTERVAL": 0.05
"TEST_NUM_STEPS": 128
"NUM_TEST_ENVS": 8

"WANDB_MODE": "disabled"
"ENTITY": ""
"PROJECT": ""
