# The learner's plant model: the plant's own equations (env.plant), as the paper assumes (the default).
# On a rig (env=cartpole_real, ...) these are the nominal equations, not the hidden true plant's.
name: nominal               # the learner's plant model: nominal (env.plant's equations) | learned (identified online: conf/model/learned.yaml)
