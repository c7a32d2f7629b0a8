"""Mutation check of the test suite: does each plausible bug make a test fail?

A test that cannot fail is a defect. Each entry below plants one bug (a sign, a factor, a
wrong axis, a forgotten reset) in the library, runs the tests that should catch it and puts
the source back. Every mutant must be killed; a survivor names a test to write. Left out, as
equivalent: changes below float64's rounding (J_r⁻¹'s φ⁴ series term), changes of which
draw gets which component (same distribution), a slower IK step (same answer), C-REPS's
damping that never decreases or scales by 1 instead of the Hessian's diagonal (more steps,
same optimum), ``reps_weights``' fallback step for an unbounded bracket (unreachable: a
Newton step always goes the way its gap says, so it stays inside), the trust regions'
floor on the relative eigenvalues (a semi-definite fit's 0 and 1e-300 give the same steps),
the widening's early stop of its bisection (more halvings, the same λ),
``deform_for``'s division by Φ's last feature (conditioning now requires it to be 1), and a
studio's reset that keeps the search's history (the session never reads it), and
``train/demo.py``'s standard deviation taken over the smaller DoF (its two DoFs' are equal).

    python tests/mutants.py            # every mutant (about an hour on 2 cores)
    python tests/mutants.py letters    # those whose file path contains "letters"

It edits the source in place and restores it, also on Ctrl-C; after a hard kill, restore
the named file with ``git checkout``. Not collected by pytest (it is no test_*.py).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: (file, text, mutant text, tests that must fail with the mutant)
MUTANTS = [
    ('vptorch/timing.py', '    if nodes > MAX_NODES:', '    if nodes > 10 * MAX_NODES:', 'tests/test_timing.py'),
    ('vptorch/mixture.py', '        nodes = check_nodes(nodes)', '        pass', 'tests/test_timing.py'),
    ('vptorch/envs/raster.py', '        if self.thickness > largest:', '        if self.thickness > 2 * largest:', 'tests/test_letters.py'),
    ('train/common.py', '        sys.exit(f"{path} holds another run ({differing}): pass --out for a new file, or "\n                 "--fresh to replace it")\n', '', 'tests/test_train_scripts.py'),
    ('vptorch/teach/session.py', 'open(Path(log_path), "x")', 'open(Path(log_path), "w")', 'tests/test_teach.py'),
    ('train/teach.py', '    if not args.replay and args.log is not None and Path(args.log).exists():', '    if False:', 'tests/test_train_scripts.py'),
    ('train/teach.py', '                 if getattr(args, k) != p.get_default(k)]', '                 if False]', 'tests/test_train_scripts.py'),
    ('vptorch/search.py', '        fingerprint["task"] = name_of(self.task)', '        pass', 'tests/test_search.py'),
    ('vptorch/search.py', '        fingerprint["dmp"] = json_options(first.dmp.state_dict())\n', '', 'tests/test_search.py'),
    ('vptorch/search.py', 'fingerprint["start"] = digest(first.y0, first.yd0, first.context)', 'fingerprint["start"] = digest(first.y0, first.context)', 'tests/test_search.py'),
    ('vptorch/dmp.py', 'for k in self._STATE_KEYS[:7] if getattr(self, k) != getattr(other, k)]', 'for k in self._STATE_KEYS[:6] if getattr(self, k) != getattr(other, k)]', 'tests/test_dmp.py'),
    ('vptorch/dmp.py', '            elif not torch.equal(ours, theirs):', '            elif not torch.equal(ours[:1], theirs[:1]):', 'tests/test_dmp.py'),
    ('vptorch/mixture.py', 'if c.dmp is not first.dmp and (differing := first.dmp.differences(c.dmp)):', 'if c.dmp is not first.dmp and repr(c.dmp) != repr(first.dmp) and (differing := first.dmp.differences(c.dmp)):', 'tests/test_mixture.py'),
    ('vptorch/policy.py', '            _check_dmp(dmp)\n            if differing', '            if differing', 'tests/test_state_dict.py'),
    ('pyproject.toml', '"vptorch.teach", ', '', 'tests/test_packaging.py'),
    ('vptorch/search.py', '            self.save(checkpoint)  # a path that cannot be written fails now', '            pass  # a path that cannot be written fails now', 'tests/test_search.py'),
    ('vptorch/search.py', 'if checkpoint is not None and self.iteration < iterations and not Path(', 'if checkpoint is not None and not Path(', 'tests/test_search.py'),
    ('vptorch/checkpoint.py', '        if isinstance(err, OSError | RuntimeError):\n', '        if isinstance(err, OSError):\n', 'tests/test_search.py'),
    ('vptorch/checkpoint.py', '            if "strerror: " in reason:', '            if False:', 'tests/test_search.py'),
    ('vptorch/checkpoint.py', '        with contextlib.suppress(OSError):  # nor a second error', '        with contextlib.suppress(FileNotFoundError):  # nor a second error', 'tests/test_search.py'),
    ('vptorch/objectives/mstep.py', '        if scatter is not covariance and is_finite(scatter):', '        if False:', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/mstep.py', '        if scatter is not covariance and is_finite(scatter):', '        if scatter is not covariance:', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/mstep.py', '    if not is_finite(covariance):\n        check_finite(theta, "theta")\n        raise', '    if False:\n        raise', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/mstep.py', '    if not is_finite(covariance):\n        check_finite(theta, "theta")\n', '    if not is_finite(covariance):\n', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/mstep.py', 'theta = as_tensor(theta, "theta") if context is None else as_finite_tensor(theta, "theta")', 'theta = as_tensor(theta, "theta")', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/mstep.py', 'and ridge == shrinkage == min_variance == prior_episodes == 0.0):', 'and ridge == 0.0):', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/mstep.py', 'return weights if total_value == 1.0 else weights / total', 'return weights if total_value > 0.5 else weights / total', 'tests/test_objectives_functional.py tests/test_objectives_reps.py'),
    ('vptorch/objectives/duals.py', '        if iteration == max_iter:\n', '        if False:\n', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/duals.py', 'gap = mean - log(total) + log_n - epsilon', 'gap = mean + log_n - epsilon', 'tests/test_objectives_functional.py'),
    ('vptorch/_torchrl.py', '        distribution.set_default_validate_args(before)', '        pass', 'tests/test_actor.py'),
    ('vptorch/_torchrl.py', '        distribution.set_default_validate_args(before)', '        distribution.set_default_validate_args(True)', 'tests/test_actor.py'),
    ('vptorch/actor.py', '        with keeping_validate_args():\n            from torchrl.data', '        if True:\n            from torchrl.data', 'tests/test_actor.py'),
    ('vptorch/mixture.py', 'choice = torch.multinomial(self.weights, max(n, 1), replacement=True,', 'choice = torch.multinomial(self.weights, n, replacement=True,', 'tests/test_mixture.py'),
    ('vptorch/corrections.py', '        if hi > 1e300:\n', '        if hi > 1e300 and False:\n', 'tests/test_corrections.py'),
    ('vptorch/methods.py', 'scaled = (costs - costs.min()) / spread if spread > 0 else torch.zeros_like(costs)', 'scaled = (costs - costs.min()) / spread', 'tests/test_methods.py tests/test_policy_search_suite.py tests/test_mixture.py'),
    ('vptorch/objectives/trust_region.py', 'if smallest < -1e-8 * max(1.0, largest):', 'if smallest < -1e-2 * max(1.0, largest):', 'tests/test_objectives_functional.py tests/test_objectives_reps.py tests/test_search.py'),
    ('vptorch/objectives/mstep.py', 'covariance = covariance / (1.0 - leverage).clamp_min(1e-12)', 'covariance = covariance / (1.0 - leverage)', 'tests/test_objectives_functional.py tests/test_objectives_reps.py tests/test_search.py'),
    ('vptorch/objectives/duals.py', 'step = max(min(step, 2.0), -2.0)', 'step = step', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/duals.py', 'if eta_now + eta_step <= 0:', 'if False:', 'tests/test_objectives_functional.py tests/test_objectives_reps.py'),
    ('vptorch/objectives/duals.py', 'if trial_value.item() <= old_value + 1e-15 * abs(old_value):', 'if True:', 'tests/test_objectives_functional.py tests/test_objectives_reps.py'),
    ('vptorch/objectives/duals.py', 'kl = a_mean - lse + log_n  # the log-sum-exp', 'kl = a_mean + log_n  # the log-sum-exp', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/duals.py', 'params, value, a, w, lse = trial, trial_value, trial_a, trial_w, trial_lse', 'params, value, a, w, lse = trial, trial_value, trial_a, trial_w, lse', 'tests/test_objectives_functional.py'),
    ('vptorch/rotations.py', 'if not (worst <= tolerance and det > 0):', 'if not (worst <= tolerance):', 'tests/test_rotations.py'),
    ('vptorch/rotations.py', 'if not (worst <= tolerance and det > 0):', 'if not (det > 0):', 'tests/test_rotations.py'),
    ('vptorch/rotations.py', 'tolerance = max(1e-6, 100 * torch.finfo(R.dtype).eps)', 'tolerance = 1e-6', 'tests/test_rotations.py'),
    ('vptorch/search.py', 'if not isinstance(progress, bool):', 'if not isinstance(progress, bool | str):', 'tests/test_search.py'),
    ('vptorch/search.py', 'if desc is not None and not isinstance(desc, str):', 'if False:', 'tests/test_search.py'),
    ('vptorch/_checks.py', 'return math.isfinite(values.sum().item()) or bool((values * 0).sum() == 0)', 'return math.isfinite(values.sum().item()) or bool((values * 0).sum() != 0)', 'tests/test_objectives_functional.py tests/test_dmp.py'),
    ('vptorch/_checks.py', 'if context.dim() == 1 and context.tolist()[-1] == 1:', 'if context.dim() == 1 and context.tolist()[0] == 1:', 'tests/test_viapoints.py'),
    ('vptorch/viapoints.py', '.max()) <= math.sqrt(bound):', '.max()) <= bound:', 'tests/test_viapoints.py'),
    ('vptorch/viapoints.py', '(*batch_strides, W * (s0 + s1), s0, s1)', '(*batch_strides, W * s0, s0, s1)', 'tests/test_viapoints.py'),
    ('vptorch/viapoints.py', 'times = list(map(_TIME, via_points))  # C-level', 'times = list(map(_TIME, via_points))[1:]  # C-level', 'tests/test_viapoints.py'),
    ('vptorch/objectives/duals.py', 'torch.special.xlogy(weights, weights * n)', 'torch.special.xlogy(weights, weights)', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/duals.py', 'lse = torch.logsumexp(rewards / eta, -1) - math.log(rewards.numel())', 'lse = torch.logsumexp(rewards / eta, -1)', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/duals.py', 'return 1.0 / (weights**2).sum(-1)', 'return 1.0 / (weights**2).sum(-1) - 1', 'tests/test_objectives_functional.py tests/test_objectives_reps.py'),
    ('vptorch/objectives/duals.py', 'return eta * epsilon + v @ features.mean(0) + eta * lse', 'return eta * epsilon + v @ features[0] + eta * lse', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/mstep.py', '            leverage = (w**2).sum()', '            leverage = (w**2).sum() * 0', 'tests/test_objectives_functional.py tests/test_objectives_reps.py'),
    ('vptorch/objectives/mstep.py', 'precision = (float(prior_episodes) / n) * (slopes.T @ slopes) / n', 'precision = (float(prior_episodes) / n) * (slopes.T @ slopes)', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/mstep.py', 'covariance = (1 - shrinkage) * covariance + shrinkage * torch.diag(covariance.diagonal())', 'covariance = (1 - shrinkage) * covariance + shrinkage * torch.eye(covariance.shape[0], dtype=covariance.dtype)', 'tests/test_objectives_functional.py'),
    ('vptorch/viapoints.py', 'return mean_matrix + X @ z, posterior_tril', 'return mean_matrix + 0.999 * X @ z, posterior_tril', 'tests/test_viapoints.py'),
    ('vptorch/timing.py', 'X = torch.matmul(SigmaHt, gain_t)', 'X = 0.99 * torch.matmul(SigmaHt, gain_t)', 'tests/test_timing.py'),
    ('vptorch/mixture.py', 'log_w = self.logits + self.marginal_log_likelihoods(fixed)', 'log_w = self.logits + 0.9 * self.marginal_log_likelihoods(fixed)', 'tests/test_mixture.py'),
    ('vptorch/objectives/mixture_em.py', 'shares[mine, k] = w_k', 'shares[mine, k] = w_k.mean()', 'tests/test_mixture.py tests/test_methods.py'),
    ('vptorch/search.py', 'context = self._sample_contexts(self.evaluation_contexts, self.evaluation_generator)', 'context = self._sample_contexts(self.evaluation_contexts, self.generator)', 'tests/test_search.py'),
    ('vptorch/checkpoint.py', '            h.update(value.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes())\n', '', 'tests/test_search.py'),
    ('vptorch/rotations.py', 'coefficient = torch.where(small, 1 / 12 + phi**2 / 720, exact)', 'coefficient = torch.where(small, 1 / 10 + phi**2 / 720, exact)', 'tests/test_rotations.py'),
    ('vptorch/rotations.py', 'return pk.quaternion_to_axis_angle(pk.standardize_quaternion(pk.matrix_to_quaternion(R)))', 'return pk.quaternion_to_axis_angle(pk.matrix_to_quaternion(R))', 'tests/test_cartesian.py'),
    ('vptorch/dmp.py', 'logits = -0.5 * (z.unsqueeze(-1) - centers) ** 2 / widths', 'logits = -0.5 * (z.unsqueeze(-1) - centers) ** 2 / widths.sqrt()', 'tests/test_dmp.py'),
    ('vptorch/dmp.py', 'psi = torch.softmax(logits, dim=-1) * z.unsqueeze(-1)', 'psi = torch.softmax(logits, dim=-1)', 'tests/test_dmp.py'),
    ('vptorch/_quadrature.py', 'response = response[..., :, 1] * tau_squared', 'response = response[..., :, 1]', 'tests/test_dmp.py'),
    ('vptorch/_quadrature.py', 'block = torch.einsum("i,tik->tk", a2, states) + tau_squared * basis(times)', 'block = torch.einsum("i,tik->tk", a2, states)', 'tests/test_dmp.py'),
    ('vptorch/corrections.py', 'target = radius**2 * residual.shape[0]', 'target = radius**2', 'tests/test_corrections.py'),
    ('vptorch/corrections.py', 'factor = L + (torch.sqrt(torch.tensor(1.0 + lam, dtype=L.dtype)) - 1) * (L @ Q) @ Q.mT', 'factor = L + (torch.sqrt(torch.tensor(1.0 + lam, dtype=L.dtype)) - 1) * L', 'tests/test_corrections.py'),
    ('vptorch/corrections.py', 'C = H @ policy.covariance_matrix @ H.mT + H_d @ H.mT + torch.diag(noise)', 'C = H @ policy.covariance_matrix @ H.mT + torch.diag(noise)', 'tests/test_corrections.py'),
    ('vptorch/corrections.py', '        widened = policy.covariance_matrix + sigma_d\n', '        widened = policy.covariance_matrix + 0.5 * sigma_d\n', 'tests/test_corrections.py'),
    ('vptorch/timing.py', '- chol.diagonal(dim1=-2, dim2=-1).log().sum(-1)', '- 0.5 * chol.diagonal(dim1=-2, dim2=-1).log().sum(-1)', 'tests/test_timing.py tests/test_mixture.py'),
    ('vptorch/timing.py', 'log_evidence = total - torch.logsumexp(log_prior, 0)', 'log_evidence = total', 'tests/test_timing.py tests/test_mixture.py'),
    ('vptorch/timing.py', 'density = density / torch.sum(density * log_quadrature.exp())', 'density = density', 'tests/test_timing.py tests/test_mixture.py'),
    ('vptorch/timing.py', '    innovation[..., -1] -= offset\n', '', 'tests/test_timing.py'),
    ('vptorch/timing.py', 'centre = torch.cumsum(w, 0) - 0.5 * w', 'centre = torch.cumsum(w, 0)', 'tests/test_timing.py tests/test_mixture.py'),
    ('vptorch/timing.py', 'second = (spread[:, :, None] * spread[:, None, :]).add_(self.covariances)', 'second = (0 * spread[:, :, None] * spread[:, None, :]).add_(self.covariances)', 'tests/test_timing.py tests/test_mixture.py'),
    ('vptorch/timing.py', 'lo = max(0.0, via.time - _TRUNCATION * via.time_std)', 'lo = max(0.0, via.time - 0.5 * _TRUNCATION * via.time_std)', 'tests/test_timing.py'),
    ('vptorch/methods.py', 'centred = theta - old_mean  # the covariance around the *old* mean (PI^BB)', 'centred = theta - theta.mean(0)', 'tests/test_methods.py tests/test_policy_search_suite.py'),
    ('vptorch/methods.py', 'weights = torch.softmax(-self.eliteness * scaled, 0)', 'weights = torch.softmax(-0.5 * self.eliteness * scaled, 0)', 'tests/test_methods.py tests/test_policy_search_suite.py'),
    ('vptorch/objectives/trust_region.py', 'self.mean_at_one = 0.5 * float(whitened.pow(2).sum(0).mean().detach())', 'self.mean_at_one = float(whitened.pow(2).sum(0).mean().detach())', 'tests/test_objectives_functional.py tests/test_objectives_reps.py'),
    ('vptorch/objectives/trust_region.py', 'return 0.5 * float((x - torch.log1p(x)).sum())', 'return float((x - torch.log1p(x)).sum())', 'tests/test_objectives_functional.py tests/test_objectives_reps.py'),
    ('vptorch/teachers.py', 'if float(deviation[worst]) <= self.threshold:', 'if float(deviation[worst]) < self.threshold:', 'tests/test_search.py tests/test_letters.py'),
    ('vptorch/teachers.py', '            policy = policy.condition([via])  # execute the corrected mean again\n', '', 'tests/test_search.py tests/test_letters.py'),
    ('vptorch/teachers.py', 'mean = mean.reshape(-1, *mean.shape[-2:])[0]', 'mean = mean.reshape(-1, *mean.shape[-2:])[-1]', 'tests/test_search.py tests/test_letters.py'),
    ('vptorch/envs/letters.py', 'x = start[0] + phi[..., 0] * rel[..., 0] - phi[..., 3] * rel[..., 1]', 'x = start[0] + phi[..., 0] * rel[..., 0] + phi[..., 3] * rel[..., 1]', 'tests/test_letters.py'),
    ('vptorch/envs/letters.py', '            out_pen.append(to_word)\n            out_word.append(to_pen)', '            out_pen.append(to_pen)\n            out_word.append(to_word)', 'tests/test_letters.py'),
    ('vptorch/envs/letters.py', 'squared.amin(-2).clamp_min_(0)', 'squared.amin(-1).clamp_min_(0)', 'tests/test_letters.py'),
    ('vptorch/envs/letters.py', 'n = on if self.reward == "paper" else (on - off).clamp_min(0)', 'n = on if self.reward == "paper" else on', 'tests/test_letters.py'),
    ('vptorch/envs/letters.py', 'return on / (target.sum((-1, -2)).to(on.device) + off).to(torch.float64)', 'return on / (target.sum((-1, -2)).to(on.device)).to(torch.float64)', 'tests/test_letters.py'),
    ('vptorch/envs/letters.py', 'rotation = (u[:, 0] * 2 - 1) * math.pi / 4', 'rotation = (u[:, 0] * 2 - 1) * math.pi / 8', 'tests/test_letters.py'),
    ('vptorch/envs/letters.py', 'return context_features(rotation, 0.6 + 0.8 * u[:, 1], 0.6 + 0.8 * u[:, 2])', 'return context_features(rotation, 0.6 + 0.8 * u[:, 1], 0.6 + 0.8 * u[:, 1])', 'tests/test_letters.py'),
    ('vptorch/envs/letters.py', 's = (times / self.dmp.duration).clamp(0, 1) * arc[-1]', 's = (times / self.dmp.duration) ** 1.1 * arc[-1]', 'tests/test_letters.py'),
    ('vptorch/envs/letters.py', '        return torch.tensor([[px, 0.0, 0.0, -py, float(self.y0[0])],\n                             [0.0, py, px, 0.0, float(self.y0[1])]]', '        return torch.tensor([[px, 0.0, 0.0, py, float(self.y0[0])],\n                             [0.0, py, px, 0.0, float(self.y0[1])]]', 'tests/test_letters.py'),
    ('vptorch/mixture.py', 'spread = means - w @ means\n', 'spread = means - means.mean(0)\n', 'tests/test_mixture.py'),
    ('vptorch/mixture.py', 'out = torch.logsumexp(per + self.logits, -1)', 'out = torch.logsumexp(per, -1) + self.logits.max()', 'tests/test_mixture.py'),
    ('vptorch/envs/insertion.py', 'rewards = -(100.0 * distance) ** 2', 'rewards = -(100.0 * distance)', 'tests/test_insertion.py'),
    ('vptorch/envs/insertion.py', 'return (tip - self.goal).norm(dim=-1).min(dim=-1).values', 'return (tip - self.goal).norm(dim=-1)[..., -1]', 'tests/test_insertion.py'),
    ('vptorch/envs/insertion.py', 'qvel, nan=np.inf)) > 100.0).any(axis=(1, 2))', 'qvel, nan=np.inf)) > 1e9).any(axis=(1, 2))', 'tests/test_insertion.py'),
    ('vptorch/envs/insertion.py', 'return self.goal + torch.tensor([0.0, 0.0, self.box.lid + height], dtype=torch.float64)', 'return self.goal + torch.tensor([0.0, 0.0, height], dtype=torch.float64)', 'tests/test_insertion.py'),
    ('vptorch/teach/session.py', '        s.generator.set_state(snap.generator)\n', '', 'tests/test_teach.py tests/test_teach_obstacle.py'),
    ('vptorch/teach/session.py', '        s.evaluation_generator.set_state(snap.evaluation_generator)\n', '', 'tests/test_teach.py tests/test_teach_obstacle.py'),
    ('vptorch/teach/session.py', '        self._set_prior_settings(snap.prior)\n', '', 'tests/test_teach.py tests/test_teach_obstacle.py'),
    ('vptorch/teach/session.py', 'self._base, self._given, self._taught = self.task.prior, [], []', 'self._base, self._given = self.task.prior, []', 'tests/test_teach.py tests/test_teach_obstacle.py'),
    ('vptorch/teach/session.py', '            self._search.iteration = 0\n', '', 'tests/test_teach.py tests/test_teach_obstacle.py'),
    ('vptorch/objectives/reps.py', 'loss = -(weights.detach().to(log_prob.dtype) * log_prob).sum()', 'loss = -(weights.detach().to(log_prob.dtype) * log_prob).mean()', 'tests/test_objectives_reps.py tests/test_actor.py tests/test_episodic_env.py'),
    ('vptorch/objectives/reps.py', '            policy_kl = kl_divergence(fitted, reference).mean()', '            policy_kl = kl_divergence(reference, fitted).mean()', 'tests/test_objectives_reps.py tests/test_actor.py tests/test_episodic_env.py'),
    ('vptorch/objectives/reps.py', '            policy_kl = kl_divergence(pi, reference).mean()', '            policy_kl = kl_divergence(reference, pi).mean()', 'tests/test_objectives_reps.py tests/test_actor.py tests/test_episodic_env.py'),
    ('vptorch/objectives/reps.py', '        self._reference = (self.policy.mean_matrix.detach().clone(),', '        self._reference = (self.policy.mean_matrix.detach().clone() * 1.0001,', 'tests/test_objectives_reps.py tests/test_actor.py tests/test_episodic_env.py'),
    ('vptorch/objectives/reps.py', '            beta = alpha\n', '', 'tests/test_objectives_reps.py tests/test_actor.py tests/test_episodic_env.py'),
    ('vptorch/modules.py', 'return self.tril_offdiag.tril(-1) + torch.diag(self.log_diag.exp())', 'return self.tril_offdiag.tril(0) + torch.diag(self.log_diag.exp())', 'tests/test_objectives_reps.py tests/test_actor.py tests/test_episodic_env.py'),
    ('vptorch/distributions.py', 'return self.loc + (self._unbroadcasted_scale_tril @ eps.unsqueeze(-1)).squeeze(-1)', 'return self.loc + (self._unbroadcasted_scale_tril.mT @ eps.unsqueeze(-1)).squeeze(-1)', 'tests/test_distributions.py'),
    ('vptorch/methods.py', '(-rewards).detach().cpu().double().tolist())', '(rewards).detach().cpu().double().tolist())', 'tests/test_methods.py'),
    ('vptorch/methods.py', 'covariance = sigma**2 * (L0 @ C @ L0.mT)', 'covariance = sigma * (L0 @ C @ L0.mT)', 'tests/test_methods.py'),
    ('vptorch/methods.py', 'new = _refit(policy, (mean0 + L0 @ m).unsqueeze(-1), covariance, None)', 'new = _refit(policy, (mean0 + m).unsqueeze(-1), covariance, None)', 'tests/test_methods.py'),
    ('vptorch/search.py', 'policy_kl = float(torch.distributions.kl_divergence(moved, sampler).mean())', 'policy_kl = float(torch.distributions.kl_divergence(sampler, moved).mean())', 'tests/test_search.py'),
    ('vptorch/search.py', '            before_corrections = self.mean_reward()\n', '            before_corrections = 0.0\n', 'tests/test_search.py tests/test_mixture.py'),
    ('vptorch/search.py', '"entropy": float(new.entropy().reshape(-1)[0]),', '"entropy": float(old.entropy().reshape(-1)[0]),', 'tests/test_search.py'),
    ('vptorch/envs/raster.py', 'if dy * dy + dx * dx <= r * r + 1e-9]', 'if dy * dy + dx * dx < r * r - 1e-9]', 'tests/test_letters.py'),
    ('vptorch/envs/raster.py', 'span = math.floor(r + 1e-9)', 'span = math.floor(r + 1e-9) - 1', 'tests/test_letters.py'),
    ('vptorch/envs/raster.py', 'pixel = torch.round(points).long() + pad', 'pixel = torch.floor(points).long() + pad', 'tests/test_letters.py'),
    ('vptorch/envs/raster.py', 'counts = torch.ceil(step.abs().amax(-1) * (2 * math.sqrt(2))).clamp_(1, max_subdivision)', 'counts = torch.ceil(step.abs().amax(-1) * 0.5).clamp_(1, max_subdivision)', 'tests/test_letters.py'),
    ('vptorch/objectives/mixture_em.py', 'return weights[:, None] * torch.softmax(log_joint, -1), eta', 'return weights[:, None] * torch.softmax(log_joint, 0), eta', 'tests/test_methods.py tests/test_mixture.py tests/test_objectives_functional.py'),
    ('vptorch/methods.py', 'counts = (policy.weights * samples).round().long().clamp_min(2)', 'counts = (policy.weights * samples).round().long().clamp_min(1)', 'tests/test_methods.py tests/test_mixture.py tests/test_objectives_functional.py'),
    ('vptorch/methods.py', '            weights = shares.sum(-1) / K\n', '            weights = shares.sum(-1)\n', 'tests/test_methods.py tests/test_mixture.py tests/test_objectives_functional.py'),
    ('vptorch/methods.py', '            mass = shares.sum(0)\n', '            mass = policy.weights\n', 'tests/test_methods.py tests/test_mixture.py tests/test_objectives_functional.py'),
    ('vptorch/methods.py', 'if float(w.sum()) <= 1e-12 or _ess(w) < 2:', 'if float(w.sum()) <= 1e-12:', 'tests/test_methods.py tests/test_mixture.py tests/test_objectives_functional.py'),
    ('vptorch/methods.py', '            eta = etas.mean()\n', '            eta = etas[0]\n', 'tests/test_methods.py tests/test_mixture.py tests/test_objectives_functional.py'),
    # Session 17: what misuse found.
    ('vptorch/kinematics.py', 'q = torch.where(worse.unsqueeze(-1), best_q, q)', 'q = q', 'tests/test_kinematics.py'),
    ('vptorch/timing.py', 'if lo >= hi and lo == via.time <= duration:', 'if False:', 'tests/test_timing.py'),
    ('vptorch/modules.py', "        if covariance_matrix is not None:\n            covariance_matrix = as_tensor(", "        if mean_matrix is not None:\n            self.mean_matrix.copy_(mean_matrix)\n        if covariance_matrix is not None:\n            covariance_matrix = as_tensor(", 'tests/test_objectives_reps.py'),
    ('vptorch/viapoints.py', 'return time == 0.0 and derivative < 2', 'return time == 0.0 and derivative < 1', 'tests/test_viapoints.py'),
    ('vptorch/viapoints.py', 'stacklevel: int = 3):', 'stacklevel: int = 2):', 'tests/test_viapoints.py'),
    ('vptorch/teach/session.py', 'number > 1 and not line.endswith("\\n"):', 'number > 1 and line.endswith("\\n"):', 'tests/test_teach.py'),
    ('vptorch/objectives/mstep.py', '    _check_scalars(given("ridge", 0.0), given("shrinkage", 0.0), given("min_variance", 0.0),\n                   given("prior_episodes", 0.0), name=f"{name}[{{!r}}]")', '    pass', 'tests/test_search.py'),
    ('vptorch/_checks.py', '    last = context[..., -1]\n', '    if context.shape[-1] == 1:\n        return\n    last = context[..., -1]\n', 'tests/test_viapoints.py'),
    ('vptorch/policy.py', 'warn_idle_at_start(idle, stacklevel=2)', 'warn_idle_at_start(idle, stacklevel=1)', 'tests/test_viapoints.py'),
    ('vptorch/mixture.py', 'warn_idle_at_start(idle, stacklevel=2)', 'warn_idle_at_start(idle, stacklevel=1)', 'tests/test_viapoints.py'),
    # Session 19: the modules without mutants (Cartesian via-points, the covariance form,
    # the obstacle task, the actor, the episodic env, the studio's request checks).
    ('vptorch/cartesian.py', 'self.c = affine[:, self.W :] @ starts.mT  # (n, D): c_t', 'self.c = 0 * affine[:, self.W :] @ starts.mT  # (n, D): c_t', 'tests/test_cartesian.py'),
    ('vptorch/cartesian.py', 'J = torch.cat([J[..., :3, :], right_jacobian_inverse(errors) @ J[..., 3:, :]], -2)', 'J = torch.cat([J[..., :3, :], J[..., 3:, :]], -2)', 'tests/test_cartesian.py'),
    ('vptorch/cartesian.py', 'return torch.cat([self.variance, self.orientation_variance])', 'return torch.cat([self.orientation_variance, self.variance])', 'tests/test_cartesian.py'),
    ('vptorch/cartesian.py', 'p = residual[~self.is_rotation].unflatten(0, (-1, 3)).norm(dim=-1)', 'p = residual[~self.is_rotation].unflatten(0, (-1, 3))[..., :2].norm(dim=-1)', 'tests/test_cartesian.py'),
    ('vptorch/cartesian.py', 'change[row + 3:row + 6] = -TIE * errors[i] / angle[i]', 'change[row + 3:row + 6] = TIE * errors[i] / angle[i]', 'tests/test_cartesian.py'),
    ('vptorch/cartesian.py', 'candidates = torch.cat([trials + left @ gain.mT, trials])', 'candidates = torch.cat([trials - left @ gain.mT, trials])', 'tests/test_cartesian.py'),
    ('vptorch/cartesian.py', 'return model.rows(J), residual, model.noise', 'return -model.rows(J), residual, model.noise', 'tests/test_cartesian.py tests/test_corrections.py'),
    ('vptorch/cartesian.py', '            mean_matrix = mean_matrix + torch.nn.functional.pad(\n                (theta - loc).unsqueeze(-1), (mean_matrix.shape[-1] - 1, 0))\n            loc = theta\n', '            pass\n', 'tests/test_cartesian.py'),
    ('vptorch/cartesian.py', 'return 0.5 * (white.square().sum(-1) + (residual.square() / noise).sum(-1))', 'return 0.5 * (white.square().sum(-1) + residual.square().sum(-1))', 'tests/test_cartesian.py'),
    ('vptorch/cartesian.py', 'if bool((result.errors[0] > 3 * model.sigma).any()):', 'if False:', 'tests/test_cartesian.py'),
    ('vptorch/_covariance_form.py', 'return unique, merged / merged_precision.unsqueeze(-1), merged_precision.reciprocal()', 'return unique, merged / merged_precision.unsqueeze(-1), merged_precision', 'tests/test_viapoints.py'),
    ('vptorch/_covariance_form.py', 'top = torch.cat([torch.diag_embed(noise.sqrt())', 'top = torch.cat([torch.diag_embed(noise)', 'tests/test_viapoints.py'),
    ('vptorch/_covariance_form.py', 'rows = slice(start, start + P)', 'rows = slice(start, start + P - 1)', 'tests/test_viapoints.py'),
    ('vptorch/envs/obstacle.py', 'collision = (depth / self.radius).pow(2).mean(-1)', 'collision = (depth / self.radius).pow(2).sum(-1)', 'tests/test_mixture.py tests/test_teach_obstacle.py'),
    ('vptorch/envs/obstacle.py', 'at = (paths[..., 0] - self.center[0]).abs().argmin(-1, keepdim=True)', 'at = (paths[..., 0] - self.center[0]).argmin(-1, keepdim=True)', 'tests/test_mixture.py tests/test_teach_obstacle.py'),
    ('vptorch/actor.py', 'tensordict.set(self.log_prob_key, pi.log_prob(theta))', 'tensordict.set(self.log_prob_key, pi.log_prob(pi.mean))', 'tests/test_actor.py'),
    ('vptorch/envs/episodic.py', 'self._generator.manual_seed(0 if seed is None else int(seed))', 'self._generator.manual_seed(0)', 'tests/test_episodic_env.py tests/test_actor.py'),
    ('vptorch/envs/episodic.py', 'theta, self._context.reshape(-1, self.num_features))', 'theta, self._draw_context().reshape(-1, self.num_features))', 'tests/test_episodic_env.py tests/test_actor.py'),
    ('vptorch/teach/requests.py', 'if not -10 * size <= value <= 11 * size:', 'if not -10 * size <= value:', 'tests/test_teach.py'),
    ('vptorch/teach/requests.py', 'if not 0 <= t0 < t1 <= duration:', 'if not 0 <= t0 <= t1 <= duration:', 'tests/test_teach.py'),
    ('vptorch/cartesian.py', 'ftol=1e-12, gtol=1e-12, max_nfev=30 * size)', 'ftol=1e-12, gtol=1e-12, max_nfev=2 * size)', 'tests/test_cartesian.py'),
    # Session 19, second round: policies, the IK, fingerprints, checksums, the letters studio.
    ('vptorch/policy.py', 'posterior = self.condition(fixed) if fixed else self', 'posterior = self', 'tests/test_timing.py tests/test_viapoints.py'),
    ('vptorch/policy.py', 'block = self.dmp.basis_map(times, derivative).to(self.loc.dtype)', 'block = self.dmp.basis_map(times, 0).to(self.loc.dtype)', 'tests/test_distributions.py tests/test_viapoints.py tests/test_dmp.py'),
    ('vptorch/policy.py', '            mean[:, 0] = goal_mean', '            mean[:, -1] = goal_mean', 'tests/test_distributions.py tests/test_viapoints.py tests/test_mixture.py'),
    ('vptorch/policy.py', 'return kind.condition_policy(prior.condition(linear), others)', 'return kind.condition_policy(prior, others)', 'tests/test_cartesian.py'),
    ('vptorch/kinematics.py', '            success &= miss <= 10 * tolerance\n', '', 'tests/test_kinematics.py'),
    ('vptorch/kinematics.py', 'lam = damping * (size / 0.05).clamp(1e-3, 1.0)', 'lam = damping', 'tests/test_kinematics.py'),
    ('vptorch/kinematics.py', 'return p, J @ cov_q @ J.mT', 'return p, J @ cov_q', 'tests/test_kinematics.py tests/test_cartesian.py tests/test_teach_insertion.py'),
    ('vptorch/search.py', '"kl_bound": self.kl_bound, "covariance_kl_bound": self.covariance_kl_bound,', '', 'tests/test_search.py'),
    ('vptorch/search.py', '            "initial_policy": digest(*_parameters(self.policy)),\n', '', 'tests/test_search.py'),
    ('vptorch/search.py', '            fingerprint["max_components"] = self.max_components\n', '            pass\n', 'tests/test_search.py tests/test_mixture.py'),
    ('vptorch/search.py', '            "fit_options": options,', '', 'tests/test_search.py'),
    ('vptorch/search.py', '"correction_radius": self.correction_radius,', '', 'tests/test_search.py'),
    ('vptorch/checkpoint.py', '            h.update(str((value.dtype, tuple(value.shape))).encode())\n', '', 'tests/test_search.py'),
    ('vptorch/checkpoint.py', 'differing = [k for k in fields if stored.get(k) != current.get(k)]', 'differing = [k for k in fields if k in stored and stored.get(k) != current.get(k)]', 'tests/test_search.py'),
    ('vptorch/teach/letters.py', 'variance = min(g["variance"] for g in group)', 'variance = max(g["variance"] for g in group)', 'tests/test_teach.py'),
    ('vptorch/teach/letters.py', 'if distinct >= phis.shape[1]:', 'if distinct > phis.shape[1]:', 'tests/test_teach.py'),
    ('vptorch/teach/letters.py', 'std = covariance.diagonal(dim1=-2, dim2=-1).clamp_min(0).sqrt()', 'std = covariance.diagonal(dim1=-2, dim2=-1).clamp_min(0)', 'tests/test_teach.py'),
    ('vptorch/distributions.py', '            self.context.expand(batch_shape + (self.num_features,)),', '            self.context,', 'tests/test_distributions.py tests/test_mixture.py'),
    # Session 19, third round: the three studios' pictures and the session's bookkeeping.
    ('vptorch/teach/obstacle.py', 'out.append(ViaPoint(g["time"], position, g["variance"] / PIXELS**2,', 'out.append(ViaPoint(g["time"], position, g["variance"] / PIXELS,', 'tests/test_teach_obstacle.py'),
    ('vptorch/teach/obstacle.py', 'ORIGIN[1] - value / PIXELS', 'ORIGIN[1] + value / PIXELS', 'tests/test_teach_obstacle.py'),
    ('vptorch/teach/obstacle.py', 'stds = covariances.diagonal(dim1=-2, dim2=-1).clamp_min(0).sqrt() * PIXELS', 'stds = covariances.diagonal(dim1=-2, dim2=-1).clamp_min(0).sqrt()', 'tests/test_teach_obstacle.py'),
    ('vptorch/teach/obstacle.py', '"mean": rounded(means[heaviest], 4),', '"mean": rounded(means[0], 4),', 'tests/test_teach_obstacle.py'),
    ('vptorch/teach/insertion.py', 'std = covariance.diagonal(dim1=-2, dim2=-1).clamp_min(0).sqrt()', 'std = covariance.diagonal(dim1=-2, dim2=-1).clamp_min(0)', 'tests/test_teach_insertion.py'),
    ('vptorch/teach/session.py', '        self._redo.clear()\n', '', 'tests/test_teach.py tests/test_teach_obstacle.py'),
    ('vptorch/teach/session.py', 'others = models[:i] + models[i + 1:]', 'others = models', 'tests/test_teach.py tests/test_teach_obstacle.py'),
    ('vptorch/teach/session.py', '            with self._lock:\n                self._apply_pending()\n                self._record({"action": "learned"', '            with self._lock:\n                self._record({"action": "learned"', 'tests/test_teach.py tests/test_teach_obstacle.py'),
    ('vptorch/teach/session.py', 'if departed is None and logged is not None and self.rewards[-1] != logged:', 'if False:', 'tests/test_teach.py tests/test_teach_obstacle.py tests/test_train_scripts.py'),
    ('vptorch/teach/session.py', 'self._taught = self._taught + self._given', 'self._taught = self._given', 'tests/test_teach.py tests/test_teach_obstacle.py'),
    # Session 19, fourth round: the mixture's moments and densities, the scripts' resuming.
    ('vptorch/mixture.py', '        return self._batched(torch.einsum("k,kpq->pq", w, covariances) + torch.einsum(\n            "k,kp,kq->pq", w, spread, spread), 2)', '        return self._batched(torch.einsum("k,kpq->pq", w, covariances) + 0 * torch.einsum(\n            "k,kp,kq->pq", w, spread, spread), 2)', 'tests/test_mixture.py'),
    ('vptorch/mixture.py', '        covariance = torch.einsum("k,ktde->tde", w, covariances) + torch.einsum(', '        covariance = torch.einsum("k,ktde->tde", w, covariances) + 0 * torch.einsum(', 'tests/test_mixture.py'),
    ('vptorch/mixture.py', 'out = torch.logsumexp(per + self.logits, -1)', 'out = torch.logsumexp(per + self.weights, -1)', 'tests/test_mixture.py'),
    ('vptorch/mixture.py', '                       - 0.5 * len(r) * math.log(2 * math.pi))', '                       )', 'tests/test_mixture.py'),
    ('vptorch/mixture.py', 'logits = torch.cat([self.logits + math.log1p(-weight),', 'logits = torch.cat([self.logits,', 'tests/test_mixture.py tests/test_search.py'),
    ('train/common.py', 'EXTENDABLE = ("trials", "quick")', 'EXTENDABLE = ("trials", "quick", "iterations")', 'tests/test_train_scripts.py'),
    ('train/common.py', '    if fresh:\n        for checkpoint in checkpoint_paths(path):\n            checkpoint.unlink()\n', '', 'tests/test_train_scripts.py'),
    ('train/common.py', '            checkpoint.unlink(missing_ok=True)\n', '', 'tests/test_train_scripts.py'),
    ('train/common.py', '            search.fingerprint["run_config"] = {"experiment": results["experiment"],\n                                                "method": name, "config": config}\n', '', 'tests/test_train_scripts.py'),
    ('train/common.py', 'if t >= len(results["methods"].get(name, {}).get("rewards", []))]', 'if t > len(results["methods"].get(name, {}).get("rewards", []))]', 'tests/test_train_scripts.py'),
    # Session 19, fifth round: the widening's rank, the benchmark suite, the studio's server.
    ('vptorch/corrections.py', 'Q = U[:, singular > singular.max() * torch.finfo(singular.dtype).eps * max(HL.shape)]', 'Q = U[:, singular > 0]', 'tests/test_corrections.py tests/test_cartesian.py'),
    ('vptorch/corrections.py', 'scale_tril = R.mT * R.diagonal().sign()  # a positive diagonal', 'scale_tril = R.mT  # a positive diagonal', 'tests/test_corrections.py tests/test_cartesian.py'),
    ('benchmarks/policy_search.py', 'bounds = {"kl_bound": 1.0, "covariance_kl_bound": 0.5} if name.endswith("_kl") else {}', 'bounds = {}', 'tests/test_policy_search_suite.py'),
    ('benchmarks/policy_search.py', 'return None if not hit else hit[0] * samples', 'return None if not hit else (hit[0] + 1) * samples', 'tests/test_policy_search_suite.py'),
    ('vptorch/teach/server.py', 'if length > MAX_BODY:', 'if False:', 'tests/test_teach.py'),
    ('vptorch/teach/server.py', 'if not isinstance(body, dict) or set(body) != {"iterations"}:', 'if not isinstance(body, dict) or "iterations" not in body:', 'tests/test_teach.py'),
    # Session 19, sixth round: the multimodal goals' definitions, the contexts, the grid.
    ('train/multimodal.py', 'np.abs(m[name]["offset_at_obstacle"]) < 0.5 * radius))', 'np.abs(m[name]["offset_at_obstacle"]) < radius))', 'tests/test_train_scripts.py::test_the_multimodal_goals_count_what_they_say tests/test_train_scripts.py::test_multimodal_script_runs_and_reports_its_goals'),
    ('train/multimodal.py', 'if w >= 0.1 and r >= max(rewards) - 0.1 * abs(prior_reward)]', 'if w >= 0.1 and r >= max(rewards) - 0.1 * prior_reward]', 'tests/test_train_scripts.py::test_the_multimodal_goals_count_what_they_say tests/test_train_scripts.py::test_multimodal_script_runs_and_reports_its_goals'),
    ('train/multimodal.py', 'entry.setdefault("collides", []).append(bool(task(policy.mean[None])[0] < -0.5))', 'entry.setdefault("collides", []).append(bool(task(policy.mean[None])[0] < -5))', 'tests/test_train_scripts.py::test_the_multimodal_goals_count_what_they_say tests/test_train_scripts.py::test_multimodal_script_runs_and_reports_its_goals'),
    ('vptorch/envs/letters.py', 'rotation = (u[:, 0] * 2 - 1) * math.pi / 4', 'rotation = u[:, 0] * math.pi / 4', 'tests/test_letters.py tests/test_search.py'),
    ('vptorch/dmp.py', 'return torch.linspace(0.0, self.duration, num_steps, dtype=dtype, device=device)', 'return torch.linspace(0.0, self.duration, num_steps + 1, dtype=dtype, device=device)[:-1]', 'tests/test_dmp.py tests/test_letters.py'),
    # Session 19, seventh round: the torchrl loss's batch cache and its trust-region report.
    ('vptorch/objectives/reps.py', 'a.shape == b.shape and torch.equal(a, b) for a, b in zip(cached[0], inputs,', 'a.shape == b.shape for a, b in zip(cached[0], inputs,', 'tests/test_objectives_reps.py tests/test_actor.py tests/test_episodic_env.py'),
    ('vptorch/objectives/reps.py', '"alpha_covariance": torch.tensor(beta, dtype=torch.float64)', '"alpha_covariance": torch.tensor(alpha, dtype=torch.float64)', 'tests/test_objectives_reps.py tests/test_actor.py tests/test_episodic_env.py'),
    # Session 20, eighth round: modules without mutants (fingerprints, rendering, the 3-D
    # scene, the module's exact factor, symmetry, trust region, IK, the letters script).
    ('vptorch/_fingerprint.py', 'h.update(t.detach().to("cpu", torch.float64)', 'h.update(t.detach().to("cpu", torch.float32)', 'tests/test_search.py tests/test_state_dict.py tests/test_corrections.py'),
    ('vptorch/_fingerprint.py', '        if isinstance(value, torch.Tensor):\n            value = digest(value)\n        elif isinstance(value, tuple', '        if isinstance(value, torch.Tensor):\n            value = "Tensor"\n        elif isinstance(value, tuple', 'tests/test_search.py tests/test_corrections.py tests/test_timing.py'),
    ('vptorch/envs/render.py', '    model = copy.copy(model)  # a brighter', '    model = model  # a brighter', 'tests/test_insertion.py'),
    ('vptorch/envs/render.py', '        data.qpos[:] = qpos', '        data.qpos[:] = 0 * qpos', 'tests/test_insertion.py'),
    ('vptorch/teach/scene.py', '"variance": float(sigma / 100.0) ** 2}', '"variance": float(sigma / 100.0)}', 'tests/test_teach_insertion.py tests/test_teach_insertion_browser.py'),
    ('vptorch/teach/scene.py', '            state["correction_prior"]["prior"])', '            )', 'tests/test_teach_insertion.py tests/test_teach_insertion_browser.py'),
    ('vptorch/teach/scene.py', 'q = np.array([np.interp(t, times, joints[:, k]) for k in range(joints.shape[1])])', 'q = joints[0]', 'tests/test_teach_insertion.py tests/test_teach_insertion_browser.py'),
    ('vptorch/teach/scene.py', '        self._place_marker(self.session.state(), move_gizmo=False)', '        pass', 'tests/test_teach_insertion.py tests/test_teach_insertion_browser.py'),
    ('vptorch/modules.py', 'exact[1] == self.tril_offdiag._version and exact[2] == self.log_diag._version', 'True', 'tests/test_actor.py tests/test_objectives_reps.py tests/test_distributions.py'),
    ('vptorch/rotations.py', 'if not (worst <= tolerance and det > 0):', 'if not (worst <= tolerance and det > -2):', 'tests/test_rotations.py tests/test_cartesian.py'),
    ('vptorch/distributions.py', 'bool(asym > _SYMMETRY_TOLERANCE.get(matrix.dtype, 1e-6) * scale)', 'bool(asym > _SYMMETRY_TOLERANCE.get(matrix.dtype, 1e-6))', 'tests/test_distributions.py'),
    ('vptorch/distributions.py', '        new._batch_shape, new._event_shape = batch, loc.shape[-1:]\n        new._validate_args = self._validate_args', '        new._batch_shape, new._event_shape = batch, loc.shape[-1:]\n        new._validate_args = False', 'tests/test_distributions.py tests/test_viapoints.py'),
    ('vptorch/objectives/trust_region.py', '    if kl(1.0) <= bound:\n        return 1.0', '    if kl(1.0) <= bound * 1.5:\n        return 1.0', 'tests/test_objectives_functional.py tests/test_objectives_reps.py'),
    ('vptorch/objectives/trust_region.py', '        self._gap = lam.clamp_min(torch.finfo(lam.dtype).tiny) - 1', '        self._gap = lam.clamp_min(1e-3) - 1', 'tests/test_objectives_functional.py tests/test_objectives_reps.py'),
    ('vptorch/kinematics.py', '        worse = self._pose_error(q, position, rotation).norm(dim=-1) > best\n        q = torch.where(worse.unsqueeze(-1), best_q, q)', '        pass', 'tests/test_kinematics.py tests/test_insertion.py'),
    ('vptorch/kinematics.py', '        return p, J @ cov_q @ J.mT', '        return p, J @ cov_q.diagonal(dim1=-2, dim2=-1).diag_embed() @ J.mT', 'tests/test_kinematics.py tests/test_teach_insertion.py'),
    ('vptorch/kinematics.py', '            success &= miss <= 10 * tolerance', '            pass', 'tests/test_kinematics.py'),
    ('train/letters.py', '    jitter = S * torch.randn(len(vias), generator=g, dtype=torch.float64)', '    jitter = 0 * torch.randn(len(vias), generator=g, dtype=torch.float64)', 'tests/test_train_scripts.py'),
    ('train/letters.py', '    g = torch.Generator().manual_seed(10_000 + seed)', '    g = torch.Generator().manual_seed(10_000)', 'tests/test_train_scripts.py'),
    ('train/letters.py', '        entry.setdefault("final_iou", []).append(float(task.iou(search.policy.mean)))', '        entry.setdefault("final_iou", []).append(float(task.iou(search.policy.mean * 0)))', 'tests/test_train_scripts.py'),
    ('vptorch/_quadrature.py', '    t_max = max(float(times.max()), panel_width)  # at least one panel', '    t_max = max(float(times.max()), panel_width) * 0.5', 'tests/test_dmp.py'),
    ('vptorch/actor.py', '        pi = self.policy(context.to(mean_matrix))', '        pi = self.policy(context.to(mean_matrix) * 0 + 1)', 'tests/test_actor.py'),
    # Session 20, ninth round: the training scripts' measures and figures' data, the
    # obstacle's side and reward, the insertion task's distance and via-point height.
    ('train/letters_contextual.py', '    i, j = torch.triu_indices(4, 4)', '    i, j = torch.triu_indices(4, 4, 1)', 'tests/test_train_scripts.py'),
    ('train/letters_contextual.py', '    improvement = 1 - float(ctx[-1] / ctx[0])', '    improvement = 1 - float(ctx[-1] / ctx[1])', 'tests/test_train_scripts.py'),
    ('train/letters_contextual.py', '            entry.setdefault("final_iou", []).append(sum(final) / len(final))', '            entry.setdefault("final_iou", []).append(max(final))', 'tests/test_train_scripts.py'),
    ('train/letters_contextual.py', '    return task.iou(contexts @ policy.mean_matrix.mT, contexts).tolist()', '    return task.iou(contexts @ policy.mean_matrix.mT, None).tolist()', 'tests/test_train_scripts.py'),
    ('train/letters_late.py', '        entry.setdefault("reward_before", []).append(run.history[k]["reward_before_corrections"])', '        entry.setdefault("reward_before", []).append(run.history[k - 1]["reward_before_corrections"])', 'tests/test_train_scripts.py'),
    ('train/letters_late.py', '        out[name] = {"added_at_iteration": k, "jump": float(R[k] - R[k - 1]),', '        out[name] = {"added_at_iteration": k, "jump": float(R[k + 1] - R[k]),', 'tests/test_train_scripts.py'),
    ('train/letters_late.py', '                     "over_half_only": float(R[k] - base[k]),', '                     "over_half_only": float(R[k] - base[k - 1]),', 'tests/test_train_scripts.py'),
    ('train/insertion.py', '            closest = int((tip[0] - task.goal).norm(dim=-1).argmin())', '            closest = int((tip[0] - task.goal).norm(dim=-1).argmax())', 'tests/test_train_scripts.py'),
    ('train/insertion.py', '            entry["tip_path"] = tip[0, ::5].tolist()', '            entry["tip_path"] = tip[0, 5::5].tolist()', 'tests/test_train_scripts.py'),
    ('vptorch/envs/obstacle.py', '        return torch.where(y >= 0, 1.0, -1.0).to(y.dtype)', '        return torch.where(y > 0.05, 1.0, -1.0).to(y.dtype)', 'tests/test_mixture.py tests/test_teach_obstacle.py tests/test_train_scripts.py'),
    ('vptorch/envs/obstacle.py', '        miss = (paths[..., -1, :] - self.goal.to(paths)).pow(2).sum(-1)', '        miss = (paths[..., -2, :] - self.goal.to(paths)).pow(2).sum(-1)', 'tests/test_mixture.py tests/test_teach_obstacle.py'),
    ('vptorch/envs/insertion.py', '        return (tip - self.goal).norm(dim=-1).min(dim=-1).values', '        return (tip - self.goal).norm(dim=-1)[..., -1]', 'tests/test_insertion.py tests/test_train_scripts.py'),
    ('vptorch/envs/insertion.py', '        return self.goal + torch.tensor([0.0, 0.0, self.box.lid + height], dtype=torch.float64)', '        return self.goal + torch.tensor([0.0, 0.0, height], dtype=torch.float64)', 'tests/test_insertion.py tests/test_teach_insertion.py'),
    # Session 20, tenth round: the search's log and reward of a mixture, the methods'
    # options (C-REPS's baseline features, PI^BB's floor, CMA-ES's restart), teachers.
    ('vptorch/search.py', '            "sample_reward_max": float(rewards.max()),\n            **{k: info[k] for k in ("eta", "kl") if k in info},', '            "sample_reward_max": float(rewards.min()),\n            **{k: info[k] for k in ("eta", "kl") if k in info},', 'tests/test_search.py tests/test_methods.py tests/test_mixture.py tests/test_corrections.py'),
    ('vptorch/search.py', '            "sample_reward_mean": float(rewards.mean()),\n            "sample_reward_max": float(rewards.max()),\n            **{k: info[k]', '            "sample_reward_mean": float(rewards.median()),\n            "sample_reward_max": float(rewards.max()),\n            **{k: info[k]', 'tests/test_search.py tests/test_methods.py tests/test_mixture.py tests/test_corrections.py'),
    ('vptorch/search.py', '            if self.iteration > iterations:', '            if self.iteration >= iterations:', 'tests/test_search.py tests/test_methods.py tests/test_mixture.py tests/test_corrections.py'),
    ('vptorch/search.py', '            return float(rewards[self.policy.heaviest])', '            return float(rewards.max())', 'tests/test_search.py tests/test_methods.py tests/test_mixture.py tests/test_corrections.py'),
    ('vptorch/search.py', '            self.policy = new\n            before_corrections = self.mean_reward()', '            before_corrections = self.mean_reward()', 'tests/test_search.py tests/test_methods.py tests/test_mixture.py tests/test_corrections.py tests/test_train_scripts.py'),
    ('vptorch/methods.py', '                     "alpha_covariance": beta}', '                     "alpha_covariance": alpha}', 'tests/test_search.py tests/test_methods.py tests/test_mixture.py tests/test_corrections.py tests/test_objectives_reps.py'),
    ('vptorch/methods.py', '            options = options | {"prior_mean_matrix": policy.mean_matrix}', '            options = options | {"prior_mean_matrix": policy.mean_matrix * 0}', 'tests/test_search.py tests/test_methods.py tests/test_mixture.py tests/test_corrections.py'),
    ('vptorch/methods.py', '        features = context if self.baseline_features is None else self.baseline_features(\n            context)', '        features = context', 'tests/test_search.py tests/test_methods.py tests/test_mixture.py tests/test_corrections.py'),
    ('vptorch/methods.py', '        covariance = covariance + torch.diag((self.min_variance - diagonal).clamp_min(0))', '        covariance = covariance + torch.diag(self.min_variance + 0 * diagonal)', 'tests/test_search.py tests/test_methods.py tests/test_mixture.py tests/test_corrections.py tests/test_policy_search_suite.py'),
    ('vptorch/methods.py', '        if self._returned is not policy or self._es.popsize != theta.shape[0]:', '        if self._returned is None or self._es.popsize != theta.shape[0]:', 'tests/test_search.py tests/test_methods.py tests/test_mixture.py tests/test_corrections.py'),
    ('vptorch/teachers.py', '        if iteration % self.every:', '        if (iteration + 1) % self.every:', 'tests/test_search.py tests/test_methods.py tests/test_mixture.py tests/test_corrections.py tests/test_letters.py'),
    ('vptorch/teachers.py', '            policy = policy.components[policy.heaviest]', '            policy = policy.components[0]', 'tests/test_search.py tests/test_methods.py tests/test_mixture.py tests/test_corrections.py tests/test_letters.py tests/test_teach_obstacle.py'),
    # Session 20, eleventh round: the late insertion's measures, the scripts' common
    # helpers, the arm's picture and pose fields, the session's undo while learning.
    ('train/insertion_late.py', '    tip, _ = task.kinematics.forward(policy.mean_trajectory(torch.tensor([SHAFT_TIME])))', '    tip, _ = task.kinematics.forward(policy.mean_trajectory(torch.tensor([HOLE_TIME])))', 'tests/test_train_scripts.py'),
    ('train/insertion_late.py', '            row["gain"] = float(np.median(R[:, -1] - np.asarray(entry["reward_before"])))', '            row["gain"] = float(np.median(R[:, -2] - np.asarray(entry["reward_before"])))', 'tests/test_train_scripts.py'),
    ('train/common.py', '                logger.log_scalar(f"{prefix}/{key}", float(value), step=int(entry["iteration"]))', '                logger.log_scalar(f"{prefix}/{key}", float(value), step=0)', 'tests/test_train_scripts.py'),
    ('train/common.py', '    return ["".join("1" if v else "0" for v in row) for row in image.tolist()]', '    return ["".join("0" if v else "1" for v in row) for row in image.tolist()]', 'tests/test_train_scripts.py tests/test_teach.py'),
    ('vptorch/teach/insertion.py', '        samples, _ = self.kinematics.forward(joints)', '        samples, _ = self.kinematics.forward(joints * 0 + policy.mean_trajectory(self.times))', 'tests/test_teach_insertion.py'),
    ('vptorch/teach/insertion.py', '            out["orientation"] = [x / norm for x in q]', '            out["orientation"] = q', 'tests/test_teach_insertion.py'),
    ('vptorch/teach/session.py', '"can_undo": bool(self._undo) and not self.running,', '"can_undo": bool(self._undo),', 'tests/test_teach.py tests/test_teach_obstacle.py tests/test_teach_insertion.py'),
    # Session 20: finite rewards whose span overflows float64 (REPS's and PI^BB's scale).
    ('vptorch/objectives/duals.py', '        r = r / unit\n', '', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/duals.py', '    eta = spread * math.exp(x) * unit', '    eta = spread * math.exp(x)', 'tests/test_objectives_functional.py'),
    ('vptorch/methods.py', '            costs = costs / costs.abs().max()', '            pass', 'tests/test_methods.py'),
    # Session 20, twelfth round (all killed at once): the per-DoF fast path's test of
    # independence and of gradients, the covariance form's choice, the start-state cache.
    ('vptorch/viapoints.py', '    blocks_left = (scale_tril[..., j * W : (j + 1) * W, : j * W] for j in range(1, D))', '    blocks_left = (scale_tril[..., j * W : (j + 1) * W, : j * W] for j in range(2, D))', 'tests/test_viapoints.py tests/test_distributions.py tests/test_corrections.py'),
    ('vptorch/viapoints.py', '    needs_joint = torch.is_grad_enabled() and scale_tril.requires_grad', '    needs_joint = False', 'tests/test_viapoints.py tests/test_distributions.py tests/test_corrections.py'),
    ('vptorch/viapoints.py', '    return bool((touched > distinct).any())', '    return bool((touched >= distinct).any())', 'tests/test_viapoints.py tests/test_distributions.py tests/test_corrections.py'),
    ('vptorch/dmp.py', '            _same(recent[2], yd0) if yd0 is not None else recent[2] is None', '            True', 'tests/test_dmp.py'),
    # Round 13: the studio server's new limits, the Cartesian fallback, three scripts.
    ('vptorch/timing.py', 'return (signs[:, None] * R).mT', 'return R.mT', 'tests/test_timing.py'),
    ('vptorch/timing.py', '            rows += [root * node.unbroadcasted_scale_tril.mT,\n                     root * ((A_g - mean_matrix) @ policy.context)[None]]', '            rows += [root * node.unbroadcasted_scale_tril.mT]', 'tests/test_timing.py'),
    ('vptorch/teach/server.py', '        self.connection.settimeout(self.server.request_timeout)  # every read and write\n', '', 'tests/test_teach.py'),
    ('vptorch/teach/server.py', 'if length < 0:', 'if length < -1:', 'tests/test_teach.py'),
    ('vptorch/teach/server.py', '            self._discard(length)\n', '', 'tests/test_teach.py'),
    ('vptorch/teach/server.py', '        if self.close_connection:\n            self.send_header("Connection", "close")\n', '', 'tests/test_teach.py'),
    ('vptorch/teach/server.py', '        seen.add(key)\n', '', 'tests/test_teach.py'),
    ('vptorch/teach/session.py', 'field = "radius" if "radius" in record else "prior"', 'field = "prior"', 'tests/test_teach.py'),
    ('vptorch/cartesian.py', 'raise _Diverged', 'pass', 'tests/test_cartesian.py'),
    ('train/torchrl_loop.py', 'reward = float(task(policy.mean_matrix.detach().T)[0])', 'reward = float(task(start.mean_matrix.T)[0])', 'tests/test_train_scripts.py::test_the_torchrl_loop_equals_policy_search_to_the_last_digit'),
    ('train/torchrl_loop.py', 'logger.log_scalar(key, float(metrics[key]), step=iteration)', 'logger.log_scalar(key, float(metrics["eta"]), step=iteration)', 'tests/test_train_scripts.py::test_the_torchrl_loop_equals_policy_search_to_the_last_digit'),
    ('train/demo.py', 'dist = (mean - targets).norm(dim=-1)', 'dist = (mean - targets).abs().max(dim=-1).values', 'tests/test_train_scripts.py::test_demo_writes_a_figure'),
    ('train/teach.py', 'closest = int((rollout.tip[0] - insertion.goal).norm(dim=-1).argmin())', 'closest = int((rollout.tip[0] - insertion.goal).norm(dim=-1).argmax())', 'tests/test_train_scripts.py::test_replaying_the_arm_reference_log_reproduces_it_and_draws_it'),
    # Round 14: the mixture's square-root fallback by group, the 3-D scene's own checks.
    ('vptorch/timing.py', 'return torch.where(keep[group], kept_index[group], -1), shares', 'return kept_index[group], shares', 'tests/test_timing.py'),
    ('vptorch/timing.py', 'shares = torch.where(keep[group], w / mass[group], 0.0)', 'shares = torch.where(keep[group], w, 0.0)', 'tests/test_timing.py'),
    ('vptorch/timing.py', 'shares = self.weights if shares is None else shares', 'shares = self.weights', 'tests/test_timing.py'),
    ('vptorch/timing.py', 'shares = torch.where(group == index, node_shares, 0.0)', 'shares = node_shares', 'tests/test_timing.py'),
    ('vptorch/teach/scene.py', 'if not low <= sigma <= high:  # also NaN', 'if sigma < low or sigma > high:', 'tests/test_teach_insertion.py'),
    ('vptorch/teach/scene.py', '                self.time_slider.value = self._slider_time  # type: ignore[misc]\n', '', 'tests/test_teach_insertion.py'),
    ('vptorch/teach/scene.py', 'if not 0 < norm < np.inf:', 'if norm < 0:', 'tests/test_teach_insertion.py'),
    ('vptorch/mixture.py', '                continue  # the via-point\'s likelihood is 0 under it: its posterior weight is 0\n', '', 'tests/test_timing.py'),
    ('vptorch/timing.py', '    if not bool(torch.isfinite(total)):\n', '    if False:\n', 'tests/test_timing.py'),
    ('vptorch/timing.py', '    if not bool(torch.isfinite(mixture.log_evidence)):', '    if False:', 'tests/test_timing.py'),
    ('vptorch/teach/session.py', '        self._closed = True\n', '', 'tests/test_teach.py'),
    ('vptorch/teach/server.py', '        if close_session:\n            self.session.close()', '        self.session.close()', 'tests/test_teach.py'),
    ('vptorch/envs/letters.py', '        n = check_count(n, "n", minimum=0)\n', '', 'tests/test_letters.py'),
    ('vptorch/objectives/reps.py', "        check_finite(theta, repr(self.tensor_keys.action))\n", '', 'tests/test_objectives_reps.py'),
    ('vptorch/modules.py', '            raise ValueError("give covariance_matrix or scale_tril, not both")', '            pass', 'tests/test_episodic_env.py'),
    ('vptorch/envs/episodic.py', '        if tuple(theta.shape) != expected:', '        if False:', 'tests/test_episodic_env.py'),
    ('vptorch/envs/episodic.py', '        theta = check_finite(theta.to(self._dtype).reshape(-1, self.num_params), "action")', '        theta = theta.to(self._dtype).reshape(-1, self.num_params)', 'tests/test_episodic_env.py'),
    ('vptorch/timing.py', '    if starts != torch.Size():', '    if False:', 'tests/test_timing.py'),
    ('vptorch/search.py', '            teacher.check(policy)  # a schedule\'s bad via-point: now, not at its iteration\n', '            pass\n', 'tests/test_search.py'),
    ('vptorch/teachers.py', '                    if joints != dmp.num_dofs:', '                    if False:', 'tests/test_search.py'),
    ('train/teach.py', '        log.unlink()  # nothing was taught: no log of a session that never served\n', '', 'tests/test_train_scripts.py::test_teach_on_a_busy_port_says_so_and_leaves_no_log'),
    # Round 15: measures of normalised weights, the solvers' options, the duals' inputs,
    # the DMP's phase, basis and grid, a bool derivative, the simulated teacher's check.
    ('vptorch/objectives/duals.py', 'if low < 0 or worst > math.sqrt(torch.finfo(weights.dtype).eps):', 'if low < 0:', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/duals.py', 'if low < 0 or worst > math.sqrt(torch.finfo(weights.dtype).eps):', 'if worst > math.sqrt(torch.finfo(weights.dtype).eps):', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/duals.py', 'return check_positive(tol, "tol", allow_zero=True), check_count(max_iter, "max_iter")', 'return check_positive(tol, "tol", allow_zero=True), int(max_iter)', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/duals.py', 'if not bool(((eta > 0) & (eta < math.inf)).all()):  # NaN too', 'if not bool((eta > 0).all()):', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/duals.py', 'if v.shape != features.shape[1:]:', 'if v.dim() != 1:', 'tests/test_objectives_functional.py'),
    ('vptorch/_checks.py', '    if bool((times < 0).any()):\n        raise ValueError(f"{name} must be >= 0 (time since the movement\'s start)")\n    return times', '    return times', 'tests/test_dmp.py'),
    ('vptorch/dmp.py', 'if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:', 'if not isinstance(dtype, torch.dtype):', 'tests/test_dmp.py'),
    ('vptorch/_checks.py', 'if isinstance(value, bool) or value not in (0, 1, 2):', 'if value not in (0, 1, 2):', 'tests/test_dmp.py tests/test_viapoints.py'),
    ('vptorch/teachers.py', 'if self.reference.shape[1] != dmp.num_dofs:', 'if False:', 'tests/test_search.py'),
    ('vptorch/teachers.py', 'if last > dmp.duration * (1 + 1e-12):', 'if last > 3 * dmp.duration:', 'tests/test_search.py'),
    ('vptorch/teachers.py', '        self.check(policy)\n        # At t = 0', '        # At t = 0', 'tests/test_search.py'),
    ('vptorch/teachers.py', 'movable = self.times > 0', 'movable = self.times >= 0', 'tests/test_search.py'),
    ('vptorch/methods.py', 'return float(fn.effective_sample_size(weights / weights.sum(), validate=False))', 'return float(fn.effective_sample_size(weights, validate=False))', 'tests/test_methods.py'),
    ('vptorch/viapoints.py', 'num_features = check_count(num_features, "num_features")', 'num_features = int(num_features)', 'tests/test_viapoints.py'),
    # Round 15, the letter task's helpers: shapes and domains they took without a word.
    ('vptorch/envs/letters.py', '        check_shape(points, "points", [2])  # a (3,) point gave two numbers, no error\n', '', 'tests/test_letters.py'),
    ('vptorch/envs/letters.py', 'if float(times.max()) > self.dmp.duration * (1 + 1e-12):', 'if float(times.max()) > 2 * self.dmp.duration:', 'tests/test_letters.py'),
    ('vptorch/envs/letters.py', 'every, offset = check_count(every, "every"), check_count(offset, "offset", minimum=0)', 'every, offset = int(every), int(offset)', 'tests/test_letters.py'),
    ('vptorch/envs/letters.py', 'if point.shape != (2,):', 'if point.dim() != 1:', 'tests/test_letters.py'),
    ('vptorch/envs/letters.py', 'if path.shape != (block.shape[0], 2):', 'if path.dim() != 2:', 'tests/test_letters.py'),
    ('vptorch/envs/letters.py', 'smoothness = check_positive(smoothness, "smoothness")  # 0 gave a NaN path', 'smoothness = check_positive(smoothness, "smoothness", allow_zero=True)', 'tests/test_letters.py'),
    ('vptorch/envs/letters.py', 'if pens.dim() != 3 or pens.shape[-1] != 2:', 'if pens.dim() != 3:', 'tests/test_letters.py'),
    ('vptorch/envs/letters.py', '        check_shape(context, "context", [5])\n', '', 'tests/test_letters.py'),
    ('vptorch/envs/episodic.py', "if not isinstance(theta, torch.Tensor):  # 'NoneType' object has no attribute 'shape'", 'if False:', 'tests/test_episodic_env.py'),
    ('vptorch/_checks.py', 'except (TypeError, ValueError, RuntimeError) as err:  # None, a string, ...', 'except ValueError as err:', 'tests/test_episodic_env.py tests/test_search.py'),
    ('vptorch/timing.py', '    if not via.has_uncertain_time:\n        raise ValueError(f"via must be', '    if False:\n        raise ValueError(f"via must be', 'tests/test_timing.py'),
    ('vptorch/timing.py', 'raise TypeError(f"via must be a ViaPoint with time_std or time_window, got "', 'raise ValueError(f"via must be a ViaPoint with time_std or time_window, got "', 'tests/test_timing.py'),
    ('vptorch/timing.py', 'duration = check_positive(duration, "duration")  # NaN gave a grid of NaN times', 'duration = float(duration)', 'tests/test_timing.py'),
    ('vptorch/timing.py', 'if not all(hasattr(policy, name) for name in ("dmp", "y0", "yd0", "mean_matrix")):', 'if not hasattr(policy, "dmp"):', 'tests/test_timing.py'),
    ('vptorch/checkpoint.py', 'if not isinstance(state, dict) or "version" not in state:', 'if not isinstance(state, dict):', 'tests/test_search.py'),
    ('vptorch/methods.py', 'if baseline_features is not None and not callable(baseline_features):', 'if False:', 'tests/test_methods.py'),
    ('vptorch/teach/session.py', 'self.samples = check_count(samples, "samples", minimum=2)', 'self.samples = int(samples)', 'tests/test_teach.py'),
    ('vptorch/teach/session.py', '        self.correction_radius = None if correction_radius is None else check_positive(\n            correction_radius, "correction_radius")', '        self.correction_radius = None if correction_radius is None else float(\n            correction_radius)', 'tests/test_teach.py'),
    ('vptorch/teach/obstacle.py', 'self.display_samples = check_count(display_samples, "display_samples", minimum=0)', 'self.display_samples = int(display_samples)', 'tests/test_teach.py'),
    ('vptorch/teach/letters.py', 'self.times = dmp.time_grid(check_count(display_steps, "display_steps", minimum=2))', 'self.times = dmp.time_grid(int(display_steps))', 'tests/test_teach.py'),
    ('vptorch/teach/obstacle.py', 'self.num_components, self.seed = components, check_count(seed, "seed", minimum=0)', 'self.num_components, self.seed = components, int(seed)', 'tests/test_teach.py'),
    ('vptorch/policy.py', '    if not isinstance(dmp, DMP):\n        raise TypeError(f"dmp must be a vptorch.DMP, got {type(dmp).__name__}")', '    if dmp is None:\n        raise TypeError(f"dmp must be a vptorch.DMP, got {type(dmp).__name__}")', 'tests/test_distributions.py'),
    # Round 16: what --help loads; one check of an uncertain-time via-point; pycma's options;
    # the studio's labels.
    ('vptorch/teach/static/app.js', 'const spots = [-18, 6, -32, 20].flatMap', 'const spots = [-18].flatMap', 'tests/test_teach_browser.py'),
    ('vptorch/teach/static/app.js', 'scored.reduce((best, c) => (c[0] < best[0] ? c : best))', 'scored.reduce((best) => best)', 'tests/test_teach_browser.py'),
    ('vptorch/methods.py', '        if name in _LOOP_OWNED_CMA_OPTIONS:\n', '        if name in ():\n', 'tests/test_methods.py'),
    ('vptorch/methods.py', 'names = list(cma.CMAOptions(options))', 'names = list(options)', 'tests/test_methods.py'),
    ('vptorch/rotations.py', 'import torch\n\nfrom ._checks import as_finite_tensor', 'import pytorch_kinematics  # noqa: F401\nimport torch\n\nfrom ._checks import as_finite_tensor', 'tests/test_train_scripts.py::test_every_script_answers_help_without_loading_torchrl_or_pytorch_kinematics'),
    ('vptorch/kinematics.py', 'import torch\n\nfrom ._checks import', 'import pytorch_kinematics  # noqa: F401\nimport torch\n\nfrom ._checks import', 'tests/test_train_scripts.py::test_every_script_answers_help_without_loading_torchrl_or_pytorch_kinematics'),
    ('train/torchrl_loop.py', 'from vptorch.envs import LetterTask  # noqa: E402\n', 'from vptorch.envs import EpisodicEnv, LetterTask  # noqa: E402, F401\n', 'tests/test_train_scripts.py::test_every_script_answers_help_without_loading_torchrl_or_pytorch_kinematics'),
    # Round 17: the core math (the DMP's basis and quadrature, sampling, the trust regions,
    # the M-step's options, the covariance form, the duals); two survived and were killed
    # by a tighter ODE tolerance and a repeated loose row beside a near-exact one.
    ('vptorch/dmp.py', 'return torch.tensor([[0.0, 1.0], [-t * t * a * b, -t * a]], dtype=torch.float64)', 'return torch.tensor([[0.0, 1.0], [-t * t * a * b, -t * a * 1.001]], dtype=torch.float64)', 'tests/test_dmp.py'),
    ('vptorch/dmp.py', 'logits = -0.5 * (z.unsqueeze(-1) - centers) ** 2 / widths', 'logits = -0.5 * (z.unsqueeze(-1) - centers) ** 2 / (1.01 * widths)', 'tests/test_dmp.py'),
    ('vptorch/dmp.py', 'psi = torch.softmax(logits, dim=-1) * z.unsqueeze(-1)', 'psi = torch.softmax(logits, dim=-1)', 'tests/test_dmp.py'),
    ('vptorch/dmp.py', 'goal = torch.full_like(z, self.alpha * self.beta).unsqueeze(-1)', 'goal = torch.full_like(z, self.alpha * self.beta * 1.001).unsqueeze(-1)', 'tests/test_dmp.py'),
    ('vptorch/dmp.py', 'return 0.5 * min(spacing, 1.0 / (self.tau * self.alpha), self.duration)', 'return 8.0 * min(spacing, 1.0 / (self.tau * self.alpha), self.duration)', 'tests/test_dmp.py'),
    ('vptorch/dmp.py', 'default_alpha_z = math.log(100.0) / (self._tau * self._duration)', 'default_alpha_z = math.log(90.0) / (self._tau * self._duration)', 'tests/test_dmp.py'),
    ('vptorch/_quadrature.py', '_QUADRATURE_NODES = 12', '_QUADRATURE_NODES = 3', 'tests/test_dmp.py'),
    ('vptorch/_quadrature.py', 'response = response[..., :, 1] * tau_squared  # (N, Q, 2)', 'response = response[..., :, 1] * tau_squared * (1 + 1e-7)  # (N, Q, 2)', 'tests/test_dmp.py'),
    ('vptorch/_quadrature.py', 'block = torch.einsum("i,tik->tk", a2, states) + tau_squared * basis(times)', 'block = torch.einsum("i,tik->tk", a2, states) + basis(times)', 'tests/test_dmp.py'),
    ('vptorch/_quadrature.py', 'half = (0.5 * (end - start)).unsqueeze(-1)  # (N, 1)', 'half = (0.5 * (end - start) * (1 + 1e-8)).unsqueeze(-1)  # (N, 1)', 'tests/test_dmp.py'),
    ('vptorch/_quadrature.py', 'panel = torch.cat([panel[:offset], later_step @ earlier_panel + later_panel])', 'panel = torch.cat([panel[:offset], earlier_panel + later_panel])', 'tests/test_dmp.py'),
    ('vptorch/distributions.py', 'return self.loc + (self._unbroadcasted_scale_tril @ eps.unsqueeze(-1)).squeeze(-1)', 'return self.loc + (self._unbroadcasted_scale_tril.mT @ eps.unsqueeze(-1)).squeeze(-1)', 'tests/test_distributions.py'),
    ('vptorch/objectives/trust_region.py', 'return alpha**2 * self.mean_at_one', 'return alpha * self.mean_at_one', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/trust_region.py', 'return 0.5 * float((x - torch.log1p(x)).sum())', 'return 0.45 * float((x - torch.log1p(x)).sum())', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/trust_region.py', 'return (1 - beta) * self.old_S + beta * self.covariance_matrix', 'return (1 - beta) * self.old_S + beta * self.covariance_matrix * (1 + 1e-6)', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/mstep.py', 'covariance = covariance / (1.0 - leverage).clamp_min(1e-12)', 'covariance = covariance / (1.0 - 0.9 * leverage).clamp_min(1e-12)', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/mstep.py', 'covariance = (1 - shrinkage) * covariance + shrinkage * torch.diag(covariance.diagonal())', 'covariance = (1 - shrinkage) * covariance + 0.9 * shrinkage * torch.diag(covariance.diagonal())', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/mstep.py', 'precision = (float(prior_episodes) / n) * (slopes.T @ slopes) / n', 'precision = (float(prior_episodes) / n) * (slopes.T @ slopes) / (n - 1)', 'tests/test_objectives_functional.py'),
    ('vptorch/_covariance_form.py', 'return unique, merged / merged_precision.unsqueeze(-1), merged_precision.reciprocal()', 'return unique, merged / merged_precision.unsqueeze(-1), 0.5 * merged_precision.reciprocal()', 'tests/test_viapoints.py'),
    ('vptorch/_covariance_form.py', 'top = torch.cat([torch.diag_embed(noise.sqrt()).expand(batch + (R, R)),', 'top = torch.cat([torch.diag_embed((1.001 * noise).sqrt()).expand(batch + (R, R)),', 'tests/test_viapoints.py'),
    ('vptorch/viapoints.py', '    lower_rows *= inv_std\n', '    lower_rows *= inv_std * (1 + 1e-9)\n', 'tests/test_viapoints.py'),
    ('vptorch/viapoints.py', '    return mean_matrix + X @ z, posterior_tril', '    return mean_matrix + 0.999 * X @ z, posterior_tril', 'tests/test_viapoints.py'),
    ('vptorch/objectives/duals.py', 'return torch.special.xlogy(weights, weights * n).sum(-1)  # 0 log 0 = 0', 'return torch.special.xlogy(weights, weights * (n + 1)).sum(-1)  # 0 log 0 = 0', 'tests/test_objectives_functional.py'),
    ('vptorch/objectives/duals.py', 'value = eta * (epsilon + lse - log_n)', 'value = eta * (epsilon + lse - 0.99 * log_n)', 'tests/test_objectives_functional.py'),
]


def run(mutants) -> list[int]:
    survivors = []
    for i, (path, old, new, tests) in enumerate(mutants):
        file = ROOT / path
        source = file.read_text()
        if source.count(old) != 1:
            print(f"{i:3d} STALE     {path}: the text to mutate is not there once", flush=True)
            survivors.append(i)
            continue
        file.write_text(source.replace(old, new))
        try:
            start = time.perf_counter()
            result = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q",
                                     "-p", "no:cacheprovider", *tests.split()],
                                    cwd=ROOT, capture_output=True, text=True)
        finally:
            file.write_text(source)
        killed = result.returncode != 0
        first = old.strip().splitlines()[0][:60]
        print(f"{i:3d} {'killed' if killed else 'SURVIVED'}  {time.perf_counter() - start:4.0f} s"
              f"  {path}: {first}", flush=True)
        if not killed:
            survivors.append(i)
    return survivors


def main() -> None:
    pattern = sys.argv[1] if len(sys.argv) > 1 else ""
    chosen = [m for m in MUTANTS if pattern in m[0]]
    survivors = run(chosen)
    print(f"{len(chosen) - len(survivors)} of {len(chosen)} mutants killed")
    sys.exit(1 if survivors else 0)


if __name__ == "__main__":
    main()
