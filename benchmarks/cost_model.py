"""The exact matrix products of one update round, from the network shapes alone.

``update_matmuls(trainer)`` lists every product of ``Trainer.update`` of every agent as
(kind, rows, k, n): forward passes, weight gradients where parameters are trained and input
gradients where something upstream is differentiated. ``tests/test_cost_model.py`` checks
the count against the products JAX traces; ``train_throughput.py`` turns it into the
round's FLOPs and its FLOP floor.
"""

from __future__ import annotations


def mlp_matmuls(sizes: tuple[int, ...], batch: int, weight_grad: bool = False, input_grad: bool = False) -> list:
    """The products of an MLP's forward pass over ``batch`` rows and of its backward pass:
    forward x @ W is ("forward", batch, in, out); the backward pass has weight gradients
    x^T @ dy ("weight_grad", batch, in, out) if ``weight_grad``, and input gradients dy @ W^T
    ("input_grad", batch, in, out) of every layer but the first whenever anything is
    differentiated, and of the first if ``input_grad``."""
    layers = list(zip(sizes[:-1], sizes[1:]))
    out = [("forward", batch, k, n) for k, n in layers]
    if weight_grad:
        out += [("weight_grad", batch, k, n) for k, n in layers]
    if weight_grad or input_grad:
        out += [("input_grad", batch, k, n) for k, n in layers[0 if input_grad else 1 :]]
    return out


def matmul_flops(matmuls: list) -> int:
    """FLOPs of (kind, rows, k, n) products, 2 per multiply-add."""
    return sum(2 * rows * k * n for _, rows, k, n in matmuls)


def update_matmuls(trainer) -> list:
    """Every matrix product of one update of every agent (``Trainer.update``), for MADDPG and the
    variance constraint (not ``--risk cvar``)."""
    c = trainer.cfg
    B, K, A, C = c.batch_size, c.variance_samples, c.n_agents, len(trainer.critic_names)
    H, D = trainer.critic_sizes["q"][1], trainer.action_dim

    def actors(batch, **kw):
        return [m for s in trainer.actor_sizes for m in mlp_matmuls(s, batch, **kw)]

    def critics(n, batch, **kw):
        return n * mlp_matmuls(trainer.critic_sizes["q"], batch, **kw)

    total = actors(B) + critics(C * A, B)  # target actions and target critics
    total += critics(C * A, B, weight_grad=True)  # critic regression
    total += actors(B, weight_grad=True)  # actor forward + backward
    # critics in the actor loss: every critic's first-layer product of the batch input once per
    # call (the samples of a vmap share it), then per own action its rows and the layers above,
    # differentiated down to the own action where the actor's gradient flows through it
    first = A * [("forward", B, trainer.critic_in, H)]
    above = trainer.critic_sizes["q"][1:]
    own = A * ([("forward", B, D, H), ("input_grad", B, D, H)] + mlp_matmuls(above, B, input_grad=True))
    total += first + own  # DDPG's term: the actor's critic at its action
    term = c.actor_variance if c.constrained and c.constraint == "actor" else None
    if term == "action":  # Q and the variance critic at the sampled own action
        total += 2 * (first + own)
    elif term == "step":  # Q at K sampled own actions
        total += first + K * own
    elif term == "choice":  # Q at each one-hot own action, not differentiated
        total += first + D * A * ([("forward", B, D, H)] + mlp_matmuls(above, B))
    if c.constrained:
        if c.variance_critic == "direct":
            total += critics(A, B)  # Q(x, a) in the TD error
        # Lambda(x) from K sampled joint actions: the actors run once (the samples share their
        # outputs), the Q and variance critics once per sample
        if "penalised" in trainer.critic_names:
            total += actors(B) + critics(2 * A * K, B)  # in the penalised target
        if c.variance_estimate == "rollout":  # Lambda_hat(s0): one actor pass per rollout step
            total += trainer.T * actors(c.rollout_states * c.rollout_samples)
        else:
            total += actors(c.start_states) + critics(2 * A * K, c.start_states)
    return total


def update_flops(trainer) -> int:
    """Matmul FLOPs of one update of every agent (2 per multiply-add), exactly."""
    return matmul_flops(update_matmuls(trainer))
