# The learner's plant model identified online from its own transitions (torchrl_kdhp/models.py):
# x' = x + delta([x, u] / scale), one model per run, scale = env.kernel_scale and env.action_bound; the
# stage cost stays the designer's. Each transition updates the model, then the critic and actor learn on it
# with the model's autograd F = dx'/dx and G = dx'/du. For the designs that use a model (dhp, hdp, gdhp,
# kdhp, khdp); adhdp needs none.
name: learned               # the learner's plant model: nominal | learned (identified online from its transitions)
network: linear             # linear: delta = W^T phi, the monomials of the scaled [x, u] up to `degree`, by recursive least squares | mlp: a one-hidden-layer net of the scaled state's rate, one Adam step per transition
degree: 1                   # linear: 1 (x' = x + A z + c), 2 or 3
p0: 1.0e+4                  # linear: RLS prior P = p0 I (a ridge of 1 / p0 on the weights)
forgetting: 1.0             # linear: RLS forgetting factor in (0, 1]; 1 fits all transitions alike
bounded_forgetting: false   # linear: with forgetting < 1, keep trace(P) <= p0 * features (no windup while the state sits still)
hidden: 20                  # mlp: hidden units
activation: tanh            # mlp: tanh | sigmoid
init_range: 0.1             # mlp: initial weights uniform in +-init_range
lr: 1.0e-2                  # mlp: Adam's rate
excitation_std: 0.2         # m/s^2: Gaussian noise on the applied action while learning, the probing signal that tells G from F (0: none; chosen on tuning seeds, docs/results/family.md)
