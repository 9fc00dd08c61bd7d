"""Action heads: how an actor's output and the policy's noise become an agent's action.

A head is one small object the trainer holds (``HEADS[Config.action_head]``): the noise it
draws, its stochastic action (``sample``: the behaviour policy, every rollout and variance
term), its greedy action, and the action DDPG's critic targets and actor gradient take
(docs/algorithm.md, "MADDPG").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from riskmarl import prng


class GumbelHead:
    """5 logits; the action is a soft Gumbel-softmax sample softmax(logits + g), temperature 1
    (openai/maddpg); greedy: the one-hot argmax. DDPG takes the sample."""

    def __init__(self, cfg, action_dim: int):
        self.action_dim = action_dim
        self.outputs = action_dim

    def noise(self, key, shape, dtype):
        return prng.gumbel(key, shape, dtype)

    def sample(self, out, noise):
        return jax.nn.softmax(out + noise, axis=-1)

    def greedy(self, out):
        return jax.nn.one_hot(jnp.argmax(out, axis=-1), self.action_dim, dtype=out.dtype)

    ddpg = sample

    def log_prob(self, out, noise):
        """log p(x | logits = out) of the sample x = softmax(out' + noise) drawn at the outputs
        out' = ``out`` held fixed, up to a constant: the Concrete density at temperature 1
        (Maddison et al. 2017), sum_j logits_j - J logsumexp_j(logits_j - log x_j) over the J
        choices (its term -2 sum_j log x_j does not depend on the logits).
        Its gradient in ``out`` is the sample's score, the likelihood ratio's."""
        log_x = jax.nn.log_softmax(jax.lax.stop_gradient(out) + noise, axis=-1)
        return jnp.sum(out, axis=-1) - self.action_dim * jax.nn.logsumexp(out - log_x, axis=-1)


class GaussianHead:
    """A tanh-bounded mean in [0, 1]^5 plus Gaussian noise, clipped to [0, 1]; greedy: the mean.
    DDPG takes the mean. The noise's std is ``exploration_std``, or learned: each actor also
    outputs a std per dimension, exploration_std x 2 sigmoid(out) in (0, 2 exploration_std)."""

    def __init__(self, cfg, action_dim: int):
        self.std, self.learned = cfg.exploration_std, cfg.gaussian_std == "learned"
        self.outputs = action_dim * (2 if self.learned else 1)

    def noise(self, key, shape, dtype):
        return prng.normal(key, shape, dtype)

    def mean_std(self, out):
        """The mean in [0, 1] and the noise's std (exploration_std at a zero output, where
        logit_reg pulls it)."""
        std = self.std
        if self.learned:
            out, raw_std = jnp.split(out, 2, axis=-1)
            std = 2.0 * std * jax.nn.sigmoid(raw_std)
        return 0.5 * (jnp.tanh(out) + 1.0), std

    def sample(self, out, noise):
        mean, std = self.mean_std(out)
        return jnp.clip(mean + std * noise, 0.0, 1.0)

    def greedy(self, out):
        return self.mean_std(out)[0]

    def ddpg(self, out, noise):
        return self.greedy(out)

    def log_prob(self, out, noise):
        """log N(z | mean, std), summed over the action's dimensions, of the unclipped sample
        z = mean' + std' noise drawn at the outputs ``out`` held fixed, up to a constant: the
        clip is a function of z, so z's score is the likelihood ratio's."""
        mean, std = self.mean_std(out)
        fixed_mean, fixed_std = self.mean_std(jax.lax.stop_gradient(out))
        z = fixed_mean + fixed_std * noise
        return jnp.sum(-0.5 * ((z - mean) / std) ** 2 - jnp.log(std) * jnp.ones_like(z), axis=-1)


HEADS = {"gumbel": GumbelHead, "gaussian": GaussianHead}
