"""ILLC: a behaviour-cloning prior, then PPO against an AIRL discriminator (paper §III-D), with BC,
GAIL, random and expert baselines and the paper's evaluation on unseen scenes."""
