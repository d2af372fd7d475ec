# TorchRL's TD3Loss (deterministic tanh actor, two Q-networks, target smoothing, delayed actor): see docs/results/baselines.md.
name: td3
step_budget: 60000          # interaction steps per run; a run without success by then is unsuccessful
eval_every: 2000            # steps between checks of the deterministic policy (a multiple of frames_per_batch)
stop_on_success: true       # end the run at its first successful check (as the protocol ends a run)
gamma: 0.99                 # training discount (J is still measured with the top-level gamma)
alive_bonus: 1.0            # training reward = reward_scale * (-cost) + alive_bonus (RewardScaling)
reward_scale: 1.0
episode_steps: 1000         # training episodes are cut here (StepCounter)
init_random_frames: 1000    # uniform random actions first
frames_per_batch: 50        # collector batch; then frames_per_batch * updates_per_step gradient steps
updates_per_step: 1
batch_size: 256
buffer_size: 100000
hidden: 64                  # units per hidden layer (an earlier SAC prototype used 128; 64 is 1.7x cheaper on CPU)
layers: 2
scale_inputs: true          # divide states by env.actor_scale before the networks (raw states: 1 of 3 single-link runs
                            # succeeded, scaled 4 of 4: docs/results/baselines.md)
lr_actor: 3.0e-4
lr_critic: 3.0e-4
tau: 0.005                  # SoftUpdate
exploration_noise: 1.0      # std of the Gaussian action noise, m/s^2 (TorchRL does not scale it to the bound)
policy_noise: 2.0           # target policy smoothing noise std, m/s^2
noise_clip: 5.0
policy_delay: 2             # actor and target updates every policy_delay critic updates
