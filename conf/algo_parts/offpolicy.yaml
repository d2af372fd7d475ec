# What TorchRL's DDPG, TD3 and SAC share (algo/ddpg.yaml, td3.yaml, sac.yaml add their own).
step_budget: 60000          # interaction steps per run; a run without success by then is unsuccessful
eval_every: 2000            # steps between checks of the deterministic policy (a multiple of frames_per_batch)
stop_on_success: true       # end the run at its first successful check (as the protocol ends a run)
gamma: 0.99                 # training discount (J is still measured with the top-level gamma)
alive_bonus: 1.0            # training reward = reward_scale * (-cost) + alive_bonus (RewardScaling)
reward_scale: 1.0           # see alive_bonus
episode_steps: 1000         # training episodes are cut here (StepCounter)
init_random_frames: 1000    # uniform random actions first
frames_per_batch: 50        # collector batch; then frames_per_batch * updates_per_step gradient steps
updates_per_step: 1         # gradient steps per collected frame
batch_size: 256             # replay minibatch
buffer_size: 100000         # replay buffer capacity (transitions)
hidden: 64                  # units per hidden layer (an earlier SAC prototype used 128; 64 is 1.7x cheaper on CPU)
layers: 2                   # hidden layers of the actor and critic MLPs
scale_inputs: false         # divide states by env.actor_scale before the networks
lr_actor: 3.0e-4            # Adam
lr_critic: 3.0e-4           # Adam
tau: 0.005                  # SoftUpdate
