r"""A formation follower that avoids collisions: the converging position follower with barrier potentials.

**Plant and notation.** Follower i's mass centre :math:`p_i` obeys :math:`\dot p_i = T(\theta_i)\nu_i` (T invertible,
:mod:`baselines.pbc_position_follower`) and :math:`M\dot\nu_i = (J_{22} - R_{22})\nu_i + u_i` (paper eq. (24),
:mod:`pbc_envs.dynamics`). It is a disc of radius :math:`R_i`; the other bodies j (robots, the leader included,
and static obstacles) are discs of centre :math:`c_j` and radius :math:`R_j` (:mod:`pbc_envs.formation_v1`). The
*clearance* (surface gap) is :math:`g_{ij} = |p_i - c_j| - R_i - R_j`; contact is :math:`g_{ij} = 0`.

**Barrier.** For a detection distance δ > 0 and a weight κ > 0 (m²), with :math:`s = g/\delta`,

.. math::

    \beta(g) = \begin{cases} \tfrac{\kappa}{3}\,(1/s - 1)^3 & 0 < g < \delta \\ 0 & g \ge \delta \end{cases},
    \qquad \beta'(g) = -\tfrac{\kappa}{\delta}\,\frac{(1/s - 1)^2}{s^2}, \qquad
    \beta''(g) = \tfrac{2\kappa}{\delta^2}\Bigl(\frac{1/s - 1}{s^4} + \frac{(1/s-1)^2}{s^3}\Bigr),

where, with a safety margin μ ≥ 0 (``AvoidanceGains.safety_margin``, m; default 0.2 m; μ = 0: the barrier as first
shipped), g is first passed through the *margin map*
:math:`h(g) = k\,g\,(g + \mu/4)/(g + 5\mu/4)`, :math:`k = (\delta + 5\mu/4)/(\delta + \mu/4)` (β(g) stands for
:math:`\beta_0(h(g))`, :math:`\beta_0` the formula above; :math:`\beta' = \beta_0'(h)h'`,
:math:`\beta'' = \beta_0''(h)h'^2 + \beta_0'(h)h''`). h is increasing, :math:`h(0) = 0`, :math:`h(\delta) = \delta`
and :math:`g - \mu < h(g) < g` on (0, δ), :math:`h(g) = k(g - \mu + \tfrac54\mu^2/(g + \tfrac54\mu))`: the
barrier still vanishes (C²) at g = δ and blows up only at contact (as :math:`(5\delta/(kg))^3`), but well inside δ
it is that of bodies inflated by almost μ; a start inside the margin (obstacle-field starts down to 1 mm) has a
large barrier, not an infinite one. Either way β ≥ 0 is a function of the pair's
clearance only, so everything below holds for it as written. This is
a Khatib-type repulsive potential (O. Khatib, *Real-time obstacle avoidance for manipulators and mobile
robots*, IJRR 5(1), 1986; the avoidance functions of D. M. Stipanović et al., *Cooperative avoidance control for
multiagent systems*, J. Dyn. Sys. Meas. Control 129(5), 2007, have the same shape): β ≥ 0, β → ∞ as g → 0⁺,
β ≡ 0 for g ≥ δ, and β is C² across g = δ (β, β', β'' all vanish there), so the law below is continuous.
Follower i's avoidance potential sums it over the bodies it sees,
:math:`\Phi_i = \sum_j \beta(g_{ij})`, with gradient and Hessian in :math:`p_i` (:math:`n_{ij} = (p_i - c_j)/
|p_i - c_j|`, pointing away from body j)

.. math::

    \nabla_{p_i}\beta(g_{ij}) = \beta'(g_{ij})\,n_{ij}, \qquad
    \nabla^2 = \beta''\,n n^\top + \frac{\beta'}{|p_i - c_j|}\,(I - n n^\top).

**The law.** The position follower of :mod:`baselines.pbc_position_follower` with the barrier added to its
potential and its gradient added to the error that shapes the desired velocity: with
:math:`e_i = p_i - p^*_i`, :math:`p^*_i = p_L + r_i` and :math:`\dot p^*_i = \dot p_L = T(\theta_L)\nu_L` (the
offsets are constant in the world frame),

.. math::

    z_i = e_i + \nabla_{p_i}\Phi_i, \qquad w_i = \dot p^*_i - k_e\,\sigma(z_i), \qquad \nu^*_i = T(\theta_i)^{-1} w_i,
    \qquad \sigma(z) = \frac{z}{\sqrt{1 + |z|^2/\rho^2}},

    V_i = k_p\bigl(\tfrac12|e_i|^2 + \Phi_i\bigr), \qquad
    \hat H_i = \tfrac12 \bar y_i^\top M \bar y_i + V_i, \qquad \bar y_i = \nu_i - \nu^*_i,

    u_i = -(J_{22} - R_{22})\nu^*_i + M\dot\nu^*_i - T(\theta_i)^\top k_p z_i - C\bar y_i ,

Theorem 1's input (:mod:`baselines.theorem1`, paper eqs. (11)–(17)) with :math:`\gamma = -M^{1/2}\nu^*`,
:math:`\Psi = p` and :math:`\nabla W = k_p z_i`. :math:`\dot\nu^*_i` is the total derivative along the motion; it
needs :math:`\ddot p^*_i` (the leader's acceleration) and :math:`\dot z_i = \dot e_i + \sum_j \nabla^2\beta_{ij}
(\dot p_i - \dot c_j)`, i.e. the other bodies' velocities :math:`\dot c_j` (0 for obstacles).

**Braking governor** (``AvoidanceGains.braking_deceleration`` a, default 0.5 m/s²; None: off, the law as first
shipped). The barrier alone leaves the follower's speed towards a body at up to k_e ρ until the barrier's gradient
outgrows the formation error, :math:`|\beta'(g)| > e_i^\top n_{ij}`: with |e| ≈ 5 m (a follower starting across
the leader from its slot) that is g ≈ 0.5 m, less than the 0.8–1.7 m that braking 2 m/s needs at the input box's
2.4–3 m/s² (the paper robot: :math:`u_{1,\max}/\tilde m = 100/33`, :math:`d\,u_{2,\max}/\tilde I = 1.2 \cdot 50/24.7`),
so ν̇* leaves the box and the follower meets the body with its input saturated. The governor scales the
kinematic correction by a factor λ ∈ (0, 1],

.. math::

    w_i = \dot p^*_i - k_e\,\lambda_i\,\sigma(z_i), \qquad
    \lambda_i = \Bigl(1 + \sum_j \chi(g_{ij})\,\frac{(c_{ij}^+)^4}{(a\,g_{ij})^2}\Bigr)^{-1/4}, \qquad
    c_{ij} = k_e\,\sigma(z_i)^\top n_{ij},

where :math:`c_{ij}` is the speed at which the correction closes on body j and χ is 1 up to ``braking_range``/2
(D, default 3 m, at most the env's ``sensing_radius``), a C¹ smoothstep to 0 at D: the correction's closing speed
is at most :math:`\lambda c_{ij} \le v_{\max}(g_{ij}) = \sqrt{a\,g_{ij}}` wherever χ = 1, the speed from which
deceleration a stops in half the gap (both robots of a pair brake). λ = 1 while nothing is approached (escape is
never slowed) and at a slot (z = 0), so the formation's equilibria are unchanged. λ is C¹ in the positions, so
ν* stays C¹ and ν̇* (its rate: :func:`braking_throttle`) bounded. **The storage argument is unchanged**: every
balance below holds with :math:`k_e z^\top\sigma(z)` replaced by :math:`k_e\lambda\, z^\top\sigma(z) \ge 0`
(any kinematic correction u with :math:`z^\top u \le 0` does). The governor shapes ν* only; the follower's
actual velocity is ν* + ȳ, and ȳ is driven by the potential force :math:`-T^\top k_p z` (up to 20 N at a 5 m
error), settling near :math:`|\bar y| \approx k_p|z|/C`: with the position follower's C = diag(20, 20) that is
about 1 m/s, enough to bypass the governor, so the avoidance follower's default damping injection is
C = diag(100, 100).

**Safety margin and delay prediction** (the ``combined`` scenario's collisions). Under ``combined`` (a plant 1.5×
heavier than the law's model, unmodelled damping, sensor noise, a one-step control delay, ±10 % randomization)
the governed law still met bodies at dt = 0.05: a follower reaching 0.3–2 m/s towards a body with its input
saturated from g ≈ 0.6 m on. Rerun with one perturbation off at a time (the seeds of
``docs/results/avoidance`` before this change), the one-step delay is what breaks them: without it none of the
13 ``narrow-passage`` and 3 track ``crossing`` contacts happen, and 1 of 2 stabilize ``crossing`` ones (the
heavier plant's lag is the other: without it, neither); in ``obstacle-field`` pockets both matter. Two parts:

* the margin μ above, 0.2 m by default: the distance a follower closing at its largest correction speed
  :math:`k_e\rho` = 2 m/s covers in the 75 ms that a sample's input waits and is held at dt = 0.05 with one step of
  delay (1.5 Δt: 0.15 m), plus the scenario's 2 cm position noise, rounded up;
* a *delay prediction* of the geometry (``AvoidanceGains.prediction_horizon`` τ, s; default 0.15 s; 0: off): in
  the env (:class:`AvoidanceFollower`) the barrier and the governor see every sensed body where it will be
  *relative to the follower* τ ahead: the follower's own pose advanced at constant ν
  (:func:`baselines.sampled_data.advance_moving_frame`), every sensed robot moved by
  :math:`\tau\dot p_L + \tfrac12\tau^2\ddot p_L` (the leader's observed velocity and acceleration: the sensed
  robots are already taken to move with it), the obstacles at rest, and the body placed at the follower's observed
  position plus that predicted offset :math:`\hat c_j - \hat p_i`. The formation error, the target, ν and every
  velocity are as observed. An input computed at sample k acts from sample k + d (d the delay in steps) and is
  held one period, so it acts on the state about (d + ½)Δt ahead (75 ms under ``combined`` at dt = 0.05);
  τ = 0.15 s also covers the heavier plant's lag. τ and μ were chosen on those colliding seeds (26 episodes in 7
  rows): predicting the whole state (the formation error too), τ = 0.05 / 0.1 / 0.15 / 0.2 s left 13 / 7 / 5 / 2
  of them colliding and τ = 0.15 s with μ = 0.2 m 2, but it multiplied the free-space track error by 4 (0.023 →
  0.097 m, 20 starts); the geometry alone with τ = 0.15 s, μ = 0.2 m leaves 3 (all ``narrow-passage``, the
  follower squeezed by the leader, which avoids nothing) at the free-space error of before; μ = 0.2 / 0.4 m
  without any prediction left 14 / 13.

**What the prediction does to the storage argument.** Nothing to the storage function or to the continuous-time law:
Ĥ_i, S and every state-level function of this module (:func:`avoidance_input`, :func:`avoidance_storage`, …)
have no prediction, and the balances below are theirs. The prediction is how :class:`AvoidanceFollower` *implements*
that law on a sampled, delayed plant: its barrier terms (∇Φ, its rate, λ) are the law's at the relative geometry
of the time the input acts, up to the prediction's error (second order in τ in the follower's own acceleration,
plus the noise and the plant mismatch), and they remain functions of each pair's relative position as in the law;
the formation-error terms are the observed ones. On a plant without delay (τ > 0 in continuous time) the same
error is a perturbation of the balance, not covered by it: the storage argument is the undelayed continuous-time
law's, as the emulation at the env's period already was. (:class:`AvoidanceLeader` has the margin, not the
prediction.)

**Energy balance of one follower.** As in Theorem 1 (J22 skew), :math:`\tfrac{d}{dt}\tfrac12\bar y^\top M\bar y =
-\bar y^\top(C + R_{22})\bar y - k_p z_i^\top T\bar y_i`, and with :math:`\dot p_i = T\bar y_i + w_i`

.. math::

    \frac{dV_i}{dt} = k_p\bigl(e_i^\top(\dot p_i - \dot p^*_i) + \nabla\Phi_i^\top\dot p_i\bigr)
        + k_p\sum_j \nabla_{c_j}\beta_{ij}^\top\dot c_j
      = k_p z_i^\top T\bar y_i + k_p z_i^\top w_i - k_p e_i^\top \dot p^*_i
        - k_p\sum_j \nabla_{p_i}\beta_{ij}^\top \dot c_j ,

    \frac{d\hat H_i}{dt} = -\bar y_i^\top(C + R_{22})\bar y_i - k_p k_e\, z_i^\top\sigma(z_i)
        + k_p\sum_j \beta'(g_{ij})\, n_{ij}^\top\bigl(\dot p^*_i - \dot c_j\bigr).

The last term is the barrier's rate along the *feed-forward*: it is ≤ 0 unless the formation's motion
:math:`\dot p^*_i` closes the gap to body j faster than j moves away. Consequences:

* **Static obstacles, target at rest** (:math:`\dot p^*_i = 0`, e.g. the stabilizing leader at its goal):
  :math:`d\hat H_i/dt = -\bar y^\top(C+R_{22})\bar y - k_pk_e z^\top\sigma(z) \le 0`. Ĥ_i is a storage function, so
  :math:`k_p\beta(g_{ik}) \le \hat H_i(0)` for all t: the clearance stays above the g solving
  :math:`k_p\beta(g) = \hat H_i(0)` (> 0): **no contact**, whatever the start (if collision-free).
* **Robots, joint storage** (every follower runs this law, each pairwise barrier counted once):

  .. math::

      S = \sum_i \Bigl[\tfrac12\bar y_i^\top M\bar y_i + \tfrac{k_p}{2}|e_i|^2 + k_p\Phi^{\rm obs}_i
          + k_p\beta(g_{iL})\Bigr] + k_p\sum_{i<j} \beta(g_{ij}),

      \frac{dS}{dt} = \sum_i\Bigl[-\bar y_i^\top(C + R_{22})\bar y_i - k_pk_e z_i^\top\sigma(z_i)\Bigr]
          + k_p\sum_i \nabla_{p_i}\Phi^{\rm obs}_i{}^\top \dot p_L .

  Each follower's law accounts for its own motion in every pair it is in (:math:`\nabla_{p_i}\beta_{ij}^\top\dot p_i
  + \nabla_{p_j}\beta_{ij}^\top\dot p_j = \tfrac{d}{dt}\beta_{ij}`), and the common feed-forward
  :math:`\dot p^*_i = \dot p_L` drops out of every *robot* pair because :math:`\beta(g_{ij})` depends on
  :math:`p_i - p_j` only (:math:`(\nabla_{p_i} + \nabla_{p_j})\beta_{ij} = 0`). The leader does not react to the
  followers: a leader–follower pair is the follower's full responsibility, and it is the same cancellation with
  the leader's velocity as the feed-forward (:math:`\nabla_{p_i}\beta_{iL}^\top\dot p_L + \nabla_{p_L}\beta_{iL}^\top
  \dot p_L = 0`). So **without obstacles S is non-increasing for every leader motion** (the leader under any law,
  its input bounded or not): no two robots ever touch, from any collision-free start, since
  :math:`k_p\beta(g) \le S(0)` for every pair.
* **Obstacles with a moving formation**: the residual :math:`k_p\sum_{i,k}\beta'(g_{ik})n_{ik}^\top\dot p_L` is
  positive while the leader's motion carries follower i's slot towards obstacle k, and it is unbounded as the gap
  closes (β' → −∞), so S is **not** guaranteed to be non-increasing: a leader driving the formation through an
  obstacle can, in principle, push a follower into it. Near contact the dissipation
  :math:`k_pk_e z^\top\sigma(z) \to k_pk_e\rho|z|` with :math:`|z| \approx |\beta'|` dominates the residual
  :math:`k_p|\beta'||\dot p_L|` whenever :math:`|\dot p_L| < k_e\rho` and the obstacle's gradient is not cancelled
  by another body's (a follower squeezed between two bodies, or between a body and its target, has no such
  bound): a sufficient *local* condition, not a proof. The leader itself is not covered: it follows its own law
  (:class:`~baselines.pbc_stabilizer.PBCStabilizer` / :class:`~baselines.pbc_tracker.PBCTracker`) and avoids
  nothing, so a reference through an obstacle collides the leader; only the followers avoid (unless the leader
  runs :class:`AvoidanceLeader`, below).

**An avoiding leader** (opt-in: :class:`AvoidanceLeader`, ``PBCFormation.for_env(env, avoidance=True,
leader_avoidance=True)``). The leader runs the same law with its own target and the obstacles only: its target
point is the reference's, :math:`p^*_L = p_d(t)` with :math:`\dot p^*_L = T(\theta_d)\nu_d` and
:math:`\ddot p^*_L = T'(\theta_d)\omega_d\nu_d + T(\theta_d)\dot\nu_d` (track mode: the reference pose,
velocity and acceleration of the leader's own observation, as :class:`~baselines.pbc_tracker.PBCTracker` reads
them), or the goal :math:`p^*_L = 0` at rest (stabilize mode; only the position is stabilized, the heading is
left free: the point law has no Brockett obstruction because the heading is not part of its target), and
:math:`\Phi_L = \sum_k \beta(g_{Lk})` over the static obstacles k (the followers already take full responsibility
for every leader–follower pair, so the leader ignores them and the joint-storage argument above is untouched: it
holds for every leader motion). The leader's observation (formation_v0's single-robot observation) has no
sensing block; the obstacles are the env's static layout (``obstacle_array``: fixed or drawn at reset, then
static), known in advance like the reference path, and the leader reads all of them from the env (none is
hidden by ``sensing_radius`` or ``max_obstacles``; β is 0 beyond δ anyway). Its balance is the single follower's
with :math:`\dot c_k = 0`:

.. math::

    \frac{d\hat H_L}{dt} = -\bar y_L^\top(C + R_{22})\bar y_L - k_pk_e\lambda_L\, z_L^\top\sigma(z_L)
        + k_p\sum_k \beta'(g_{Lk})\, n_{Lk}^\top \dot p_d .

In stabilize mode (:math:`\dot p_d = 0`) Ĥ_L is a storage function and the leader never touches an obstacle from
a collision-free start (the "static obstacles, target at rest" case). In track mode the reference moves and the
same residual as the followers' remains (positive while the reference carries the target towards an obstacle,
unbounded as the gap closes): no guarantee, only the local condition :math:`|\dot p_d| < k_e\rho` of the
followers' case; a reference *through* an obstacle makes the leader stop short of it and go around (or stall
against it where the obstacle's gradient and the target's pull are collinear). The leader's tracking of its
reference is the point law's, not the tuned tracker's. Measured (``experiments/avoidance.py --leader-avoidance``,
``docs/results/avoidance-leader``, 100 starts per row, beside the avoidance followers, default gains): on
``narrow-passage`` no leader contact in any row (the plain leader: 25 % / 59 % of the episodes at dt = 0.05,
nominal / ``combined``) and one follower contact (``combined``, dt = 0.05; 2 % beside the plain leader), the leader
1.9 m off its path (it keeps its margin from the passage's discs); on ``obstacle-field`` the leader's contacts fall
from 91–100 % to 27–59 % (dt = 0.05) and 13–29 % (dt = 0.01), from starts in which the leader begins within half a
metre of an obstacle and chatters between discs under the emulated, saturated barrier, the followers' rise to 0–6 %
(none beside the plain leader), and the leader's mean distance to its reference grows from 0.04–0.49 m to
2.1–2.8 m.

What it assumes, as :mod:`baselines.pbc_position_follower`: the nominal model (M, d, R22 compensated), the
leader's acceleration and every sensed body's velocity known, continuous time, and no saturation of u (the
barrier's :math:`M\dot\nu^*` grows without bound as a gap closes; the env clips the action to ±1). The formation
is also shifted where a slot lies within δ of another body: the equilibria satisfy :math:`e_i = -\nabla\Phi_i`
(the paper's stabilizing slots leave 0.15 m between the leader's and a follower's bodies, so δ > 0.15 m moves them),
unless the pair's barrier fades at the slot (next).

**Slot fade** (``AvoidanceGains.slot_fade_radius`` E, default 1 m; None: off). With one δ for every pair, the
paper's stabilizing slots are not equilibria: the leader's barrier held the followers ≈ 0.74 m off them (12× the
leader-tracking law's free-space formation error). Capping that pair's δ at the slot's gap (``keep_slots``) keeps
the slot but leaves a barrier too short to turn a follower that crosses the leader (every stabilize ``crossing``
episode collided), and fading the barrier's *weight* towards the slot leaves a ring of local minima around it
(β grows as (δ/g)³ faster than any fade falls). The fade shrinks the barrier's *reach* instead: for the
follower–leader pair, with :math:`u = p_i - p_L - r_i` (the formation error e_i) and the slot's own gap
:math:`g_s = |r_i| - R_i - R_L`, the barrier acts on the stretched clearance

.. math::

    \hat g = \frac{g}{\sigma(u)}, \qquad \sigma(u) = \sigma_s + (1 - \sigma_s)\,\varphi(|u|^2/E^2), \qquad
    \varphi(x) = 1 - (1 - x)^3 \ (x < 1), \quad \varphi(x) = 1 \ (x \ge 1), \qquad
    \sigma_s = \operatorname{clip}(g_s/\delta,\ \text{floor},\ 1),

:math:`\beta(\hat g)` in place of β(g) (margin map and all). At least E from the slot σ = 1: the barrier as before,
reach δ; at the slot σ = σ_s and ĝ = δ g/g_s = δ, so β, β' and β'' vanish there and the slot is the leader-tracking
law's equilibrium; in between the reach shrinks smoothly from δ to the slot's gap (as ``keep_slots`` near the slot,
as the plain barrier beyond E). :math:`\beta(\hat g)` is still ≥ 0, a function of the pair's relative position
:math:`p_i - p_L` only (u and g are), C² (φ is C² at x = 1), and infinite at contact (ĝ → 0 as g → 0 because
σ ≥ σ_s > 0), so every balance above and the no-contact bound :math:`k_p\beta \le S(0)` hold as written with it.
The law needs :math:`\nabla\hat g = n/\sigma - g\nabla\sigma/\sigma^2` and, for ν̇*,
:math:`(\nabla^2\hat g)\dot r` (:func:`slot_fade` gives φ's terms; tested against finite differences). Only the
leader's row fades (in the env the leader's row is known; a sensed follower's slot is not). Along the paper
layout's radial approach (the slot 0.15 m from the leader's body) the faded barrier is 0 for the last ≈ 0.2 m before
the slot and peaks at β ≈ 0.2 (κ = 0.3 m²) 0.7 m out, where its gradient points *towards* the slot (the reach grows
with |u|); ½|e|² + β rises monotonically away from the slot along that line, so the approach meets no hill there.

**In the env** (:class:`AvoidanceFollower`, ``PBCFormation.for_env(env, avoidance=True)`` on a
:mod:`pbc_envs.formation_v1` env with ``follower_observation="leader_state"``): the law acts on the follower's
observation. The bodies come from its sensing block: each valid row gives the body's centre relative to the
follower (body frame, rotated to the world frame with the follower's own θ) and its clearance g, hence the
contact distance :math:`R_i + R_j = |p_i - c_j| - g`; the leader's position, velocity and acceleration come from the
leader block. The sensing block carries no velocities: every sensed robot is taken to move with the leader
(:math:`\dot c_j = \dot p_L`, exact for the leader and for a follower in its slot), and robot rows are told from
obstacle rows by their block. Bodies beyond ``sensing_radius`` and beyond ``max_neighbours`` / ``max_obstacles``
rows are not seen, so δ must not exceed ``sensing_radius`` (``for_env`` checks it). The law is emulated at the
env's control period (the input of the sample held), not in a sampled-data form. With
``AvoidanceGains(keep_slots=True)`` the leader's row (told by its centre matching the leader block's position) gets
δ = min(δ, |r_i| − R_i − R_L), so the barrier is 0 at the slot; every pair's β still depends on the pair's
relative position only, so the joint-storage argument is unchanged (with that pair's δ). A start that already overlaps
(g ≤ 0) has no finite barrier: g is floored at ``CLEARANCE_FLOOR`` · δ there, so the push is large but finite.

**Measured** (``experiments/avoidance.py``, ``docs/results/avoidance``: 100 seeded collision-free starts per row,
60 s (``narrow-passage``: the layout's 22 s), dt = 0.05 and 0.01, ``nominal`` and ``combined``, the leader on its
tuned PBC, default gains κ = 0.3 m², δ = 2 m, ρ = 2 m, a = 0.5 m/s², D = 3 m, C = diag(100, 100), μ = 0.2 m,
τ = 0.15 s, E = 1 m). Episodes with a follower collision: none in 35 of the 36 rows; one remains, track
``narrow-passage`` ``combined`` at dt = 0.05 (2 %, seeds 34 and 49, 11–13 steps, −0.09 / −0.11 m): the leader, which
avoids nothing, turning at up to 1.5 rad/s drives into the side of a follower that lies against a passage disc, and
a differential drive cannot move sideways (its input is saturated through the contact). With the avoiding leader
(``docs/results/avoidance-leader``) the same row keeps one such episode. Free space (``paper``, nominal, episode mean
of the formation error against the leader-tracking law's): stabilize 1.00× at both periods, track 0.52× (dt = 0.05)
and 0.61× (dt = 0.01); no episode ends by a failure. **What the slot fade and κ = 0.3 changed** (the table before,
κ = 0.1 m² and no fade): stabilize free space 12.2× → 1.00× (the barrier had moved each slot, 0.15 m from the
leader's body, to ≈ 0.74 m off); track ``crossing`` 1 % nominal at dt = 0.01 and 1 % ``combined`` at dt = 0.05 → 0 %;
``narrow-passage`` ``combined`` 3 % → 2 %. Swept first on the two ``combined`` rows at dt = 0.05 (100 starts each,
~10 s a row): without the fade, τ ∈ {0.15, 0.25, 0.35} s × μ ∈ {0.2, 0.3, 0.4} m left 3–6 %, braking 0.25 / 1 m/s²
and D = 1 / 3 m 3–5 %, κ = 0.03 m² 12 %; κ = 0.3 m² with δ = 3 m reached 0 % on both but cost 4.9× in free space
(the barrier then acts between the followers' slots, 2.98 m apart in ``paper``). With the fade (E = 1 m):
κ = 0.1 / 0.3 / 0.5 / 1 m² left 3 / 2 / 1 / 0 % on ``narrow-passage`` but κ = 1 m² (and κ = 0.3 m² with δ = 2.9 m)
ended one (two) of its episodes by a follower leaving the arena (a start 0.4 m from the leader's body, pushed off
at once); E = 2 m no better; a stronger barrier for the obstacles only (κ = 1 / 3 m², δ = 3 m) 2–6 %. Earlier
history: before the margin and the prediction (the governed law) ``crossing`` stabilize 2 % ``combined`` at
dt = 0.05, track 1 % nominal at dt = 0.01 and 3 % ``combined`` at dt = 0.05 (before the governor 9–25 % and
38–75 %); ``obstacle-field`` 1 % stabilize / 3 % track ``combined`` at dt = 0.05, 1 % track ``combined`` at
dt = 0.01 (starts with a follower a few centimetres from an obstacle in a pocket between two, its input saturated
from the first step, on the heavier, delayed ``combined`` plant); ``narrow-passage`` 13 % ``combined`` at dt = 0.05.
Diagnosed before the governor (20 starts, ``crossing``): every stabilize contact and about half the track ones are
follower–leader, the rest follower–follower, from g = 0.6 m to contact the follower's input saturated in 90–100 %
of the steps, closing at 1.1–2.5 m/s, and dt = 0.01 collides as often as 0.05: the input box, not sampling, is the
cause. The governor alone (C = 20) left track ``crossing`` at 20–25 %: the follower's actual velocity exceeded the
governed ν* by ȳ ≈ k_p|z|/C ≈ 1 m/s; with C = diag(100, 100) it reached 0 % on 20 starts.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.pbc_position_follower import (
    PositionTrackingGains,
    momentum_shift,
    point_acceleration,
    point_velocity,
    position_jacobian,
    saturation,
)
from baselines.policy import ObservationPolicy
from baselines.sampled_data import advance_moving_frame
from baselines.theorem1 import passive_output, passivity_based_input, storage_function
from pbc_envs import formation_v0, formation_v1, tasks
from pbc_envs.dynamics import RobotParams
from pbc_envs.robot_tasks import ACTION_LIMITS
from pbc_envs.tasks import split_stabilize_observation, split_track_observation

__all__ = [
    "AvoidanceGains",
    "CLEARANCE_FLOOR",
    "barrier",
    "barrier_derivatives",
    "margin_map",
    "avoidance_terms",
    "avoidance_input",
    "avoidance_storage",
    "avoidance_output",
    "pair_barrier",
    "barrier_field",
    "slot_fade",
    "AvoidanceFollower",
    "AvoidanceLeader",
]

#: Clearances are floored at this fraction of δ (an overlapping body gives a large but finite barrier).
CLEARANCE_FLOOR = 1e-3
#: A sensed robot whose centre lies within this distance (m) of the leader block's position is the leader.
LEADER_MATCH = 1e-2
#: Largest detection distance (m) and barrier weight (m²) accepted.
MAX_DETECTION_DISTANCE = 100.0
MAX_BARRIER_WEIGHT = 1e6
#: Largest braking deceleration (m/s²) accepted.
MAX_BRAKING_DECELERATION = 1e3
#: Largest safety margin (m) accepted.
MAX_SAFETY_MARGIN = 10.0
#: Largest prediction horizon (s) accepted, and the RK4 steps of the own pose's prediction.
MAX_PREDICTION_HORIZON = 1.0
PREDICTION_SUBSTEPS = 2


@dataclass(frozen=True)
class AvoidanceGains(PositionTrackingGains):
    """Gains of the avoidance follower: :class:`~baselines.pbc_position_follower.PositionTrackingGains` (k_p, k_e,
    ρ, C) plus the barrier (module docstring). Not a law of the paper; the defaults are set by hand.

    Attributes:
        barrier_weight: κ of β(g) = κ/3 (δ/g − 1)³ (m²), in (0, 1e6]. Default 0.3 m² (0.1 before the slot fade:
            with the fade the leader's barrier no longer holds a follower off its slot, so the stronger barrier that
            the track ``crossing`` and ``narrow-passage`` contacts asked for costs no free-space error).
        detection_distance: δ (m), the clearance beyond which the barrier vanishes, in (0, 100].
        keep_slots: In the env (:class:`AvoidanceFollower`), the leader–follower pair's δ is
            ``min(δ, |r_i| − R_i − R_L)``, the gap the formation itself leaves, so the barrier never acts at the
            slot and the formation's equilibria stay those of the leader-tracking law (default False: δ for every
            pair, the slot shifted where it lies within δ of the leader; the paper's stabilizing slots leave 0.15 m).

        braking_deceleration: a (m/s²) of the braking governor (module docstring, "Braking governor"): the
            correction's closing speed on a body within ``braking_range``/2 is at most √(a g); in (0, 1e3], or
            None (no governor, λ = 1). Default 0.5 m/s², a fifth of the paper robot's smallest input-box
            deceleration (2.4 m/s²), the rest left to the feed-forward and the model mismatch.
        braking_range: D (m): the governor acts on bodies with g < D (fully up to D/2), in (0, 100]; it must not
            exceed the env's ``sensing_radius`` (``for_env`` checks it, as for δ).
        safety_margin: μ (m) of the margin map h(g) = k g (g + μ/4)/(g + 5μ/4) through which the barrier and the
            governor read every clearance (module docstring, "Safety margin"), in [0, 10]; 0: the clearance itself
            (the law before). Default 0.2 m: the 75 ms a sample's input waits and is held under a one-step delay at
            dt = 0.05 at the largest correction speed k_e ρ = 2 m/s, plus a 2 cm position-noise bound, rounded up.
        prediction_horizon: τ (s): :class:`AvoidanceFollower`'s barrier and governor see the sensed bodies where
            they will be relative to the follower τ ahead (module docstring, "delay prediction"), in [0, 1]; 0: as
            observed (the law before). Default 0.15 s (a one-step delay and the hold at dt = 0.05 are 75 ms; the
            rest covers the ``combined`` plant's lag; chosen on the seeds that collided without it).
        slot_fade_radius: E (m): within E of its slot, the follower–leader pair's barrier reach shrinks from δ to
            the slot's own gap (module docstring, "Slot fade"), in (0, 100], or None (off: δ everywhere). Default
            1 m.

    ``approach_radius`` defaults to 2 m here (0.5 m in the position follower): the follower's speed relative to the
    formation, which is also its escape speed from a body, is at most k_e ρ. ``damping_gain`` defaults to
    diag(100, 100) here (20 in the position follower): the velocity error ȳ, driven by the potential force, stays
    near k_p|z|/C, small enough that the governed ν* is the motion (module docstring).
    """

    approach_radius: float = 2.0
    damping_gain: tuple = field(default=(100.0, 100.0))
    barrier_weight: float = 0.3
    detection_distance: float = 2.0
    keep_slots: bool = False
    braking_deceleration: float | None = 0.5
    braking_range: float = 3.0
    safety_margin: float = 0.2
    prediction_horizon: float = 0.15
    slot_fade_radius: float | None = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name, high, unit, off in (
            ("braking_deceleration", MAX_BRAKING_DECELERATION, "m/s²", "no braking governor"),
            ("slot_fade_radius", MAX_DETECTION_DISTANCE, "m", "no fade"),
        ):
            value = getattr(self, name)
            if value is not None and not (
                isinstance(value, int | float | np.floating)
                and not isinstance(value, bool)
                and np.isfinite(value)
                and 0.0 < value <= high
            ):
                raise ValueError(
                    f"AvoidanceGains.{name} must be None ({off}) or lie in (0, {high:g}] {unit}, got {value!r}"
                )
        for name, high in (
            ("barrier_weight", MAX_BARRIER_WEIGHT),
            ("detection_distance", MAX_DETECTION_DISTANCE),
            ("braking_range", MAX_DETECTION_DISTANCE),
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float | np.floating) and np.isfinite(value) and 0.0 < value <= high):
                raise ValueError(f"AvoidanceGains.{name} must lie in (0, {high:g}], got {value!r}")
        for name, high, unit in (
            ("safety_margin", MAX_SAFETY_MARGIN, "m"),
            ("prediction_horizon", MAX_PREDICTION_HORIZON, "s"),
        ):
            value = getattr(self, name)
            if not (
                isinstance(value, int | float | np.floating)
                and not isinstance(value, bool)
                and np.isfinite(value)
                and 0.0 <= value <= high
            ):
                raise ValueError(f"AvoidanceGains.{name} must lie in [0, {high:g}] {unit}, got {value!r}")
        if not isinstance(self.keep_slots, bool):
            raise TypeError(f"AvoidanceGains.keep_slots must be a bool, got {self.keep_slots!r}")


def margin_map(clearance: ArrayLike, margin: float, detection: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
    """``(h, h', h'')`` of the margin map h(g) = k g (g + μ/4)/(g + 5μ/4), k = (δ + 5μ/4)/(δ + μ/4) (module
    docstring, "Safety margin"), g floored at ``CLEARANCE_FLOOR`` · δ (h' and h'' then taken at the floor, as β'
    and β''); μ = 0: h(g) = g."""
    delta = np.asarray(detection, dtype=np.float64)
    g = np.maximum(np.asarray(clearance, dtype=np.float64), CLEARANCE_FLOOR * delta)
    if margin == 0.0:
        return g, np.ones_like(g), np.zeros_like(g)
    a, b = 0.25 * margin, 1.25 * margin
    k = (delta + b) / (delta + a)
    # h = k (g + a − b + b(b − a)/(g + b)), b − a = μ
    value = k * (g - margin + b * margin / (g + b))
    first = k * (1.0 - b * margin / (g + b) ** 2)
    second = k * 2.0 * b * margin / (g + b) ** 3
    return value, first, second


def barrier_derivatives(
    clearance: ArrayLike, gains: AvoidanceGains, detection: ArrayLike | None = None
) -> tuple[NDArray, NDArray, NDArray]:
    """``(β, β', β'')`` of the clearances g (any shape; module docstring): β∘h with h the margin map
    (:func:`margin_map`, the identity for ``safety_margin`` 0), 0 for g ≥ δ, g floored at ``CLEARANCE_FLOOR`` · δ;
    ``detection``: δ per entry (broadcast; default ``gains.detection_distance``)."""
    delta = gains.detection_distance if detection is None else np.asarray(detection, dtype=np.float64)
    kappa = gains.barrier_weight
    h, h_first, h_second = margin_map(clearance, gains.safety_margin, delta)  # g floored at CLEARANCE_FLOOR · δ
    s = h / delta  # > 0; = max(g/δ, CLEARANCE_FLOOR) without a margin
    active = s < 1.0
    a = np.where(active, 1.0 / s - 1.0, 0.0)  # 1/s − 1 ≥ 0
    value = kappa / 3.0 * a**3
    first = -kappa / delta * a**2 / s**2
    second = 2.0 * kappa / delta**2 * (a / s**4 + a**2 / s**3)
    # chain rule through h: (β∘h)' = β'(h) h', (β∘h)'' = β''(h) h'² + β'(h) h''
    return value, first * h_first, second * h_first**2 + first * h_second


def barrier(clearance: ArrayLike, gains: AvoidanceGains) -> NDArray[np.float64]:
    """β(g) (any shape)."""
    return barrier_derivatives(clearance, gains)[0]


def pair_barrier(positions: NDArray, radii: NDArray, gains: AvoidanceGains) -> NDArray[np.float64]:
    """β of every pair of discs (n, n), 0 on the diagonal: what a joint storage sums over i < j."""
    delta = positions[:, None, :] - positions[None, :, :]
    gap = np.hypot(delta[..., 0], delta[..., 1]) - radii[:, None] - radii[None, :]
    np.fill_diagonal(gap, np.inf)
    return barrier(gap, gains)


def slot_fade(slot_error: NDArray, slot_error_rate: NDArray, radius: float) -> tuple[NDArray, NDArray, NDArray]:
    """``(φ, ∇φ, (∇²φ) u̇)`` of the slot fade φ(u) = 1 − (1 − |u|²/E²)³ inside the fade radius E (m) and 1 beyond
    (C² across it; module docstring, "Slot fade"), for slot errors u (..., 2) and their rates u̇ (..., 2)."""
    scale = 1.0 / radius**2
    x = scale * np.sum(slot_error * slot_error, axis=-1)
    y = np.maximum(1.0 - x, 0.0)
    value = 1.0 - y**3
    first, second = 3.0 * y**2, -6.0 * y  # dφ/dx, d²φ/dx²
    slope = (2.0 * scale * first)[..., None]  # ∇φ = 2 φ'(x) u / E²
    along = np.sum(slot_error * slot_error_rate, axis=-1, keepdims=True)
    rate = (4.0 * scale**2 * second)[..., None] * slot_error * along + slope * slot_error_rate
    return value, slope * slot_error, rate


def barrier_field(
    p: NDArray,
    p_dot: NDArray,
    centres: NDArray,
    centre_velocities: NDArray,
    contact: NDArray,
    valid: NDArray,
    gains: AvoidanceGains,
    detection: NDArray | None = None,
    slots: NDArray | None = None,
) -> tuple[NDArray, NDArray, NDArray, tuple[NDArray, ...]]:
    """Φ (N,), ∇Φ (N, 2), d/dt ∇Φ (N, 2) and the bodies' geometry ``(n, |Δ|, g, ġ, ṅ)`` (each (N, m[, 2])) of
    follower positions p (N, 2) moving at ṗ against bodies (N, m, ·) (arguments: :func:`avoidance_terms`)."""
    offset = p[:, None, :] - centres
    distance = np.maximum(np.hypot(offset[..., 0], offset[..., 1]), 1e-12)
    normal = offset / distance[..., None]
    clearance = distance - contact
    relative = p_dot[:, None, :] - centre_velocities
    along = np.sum(normal * relative, axis=-1, keepdims=True)
    # the barrier's argument ĝ, its gradient G = ∇ĝ and (∇²ĝ) ṙ, ṙ = ṗ_i − ċ_j; ĝ = g: G = n, (∇²g) ṙ = (ṙ − n nᵀṙ)/|Δ|
    normal_rate = (relative - normal * along) / distance[..., None]
    argument, jacobian, curvature = clearance, normal, normal_rate
    if slots is not None:
        if gains.slot_fade_radius is None:
            raise ValueError("slots fade the barrier at the slots: they need AvoidanceGains.slot_fade_radius, got None")
        # ĝ = g/σ with σ = σ_s + (1 − σ_s) φ(Δ − r), σ_s = (|r| − contact)/δ (module docstring, "Slot fade")
        faded = np.all(np.isfinite(slots), axis=-1)
        delta = gains.detection_distance if detection is None else np.asarray(detection, dtype=np.float64)
        slot_gap = np.hypot(slots[..., 0], slots[..., 1]) - contact
        at_slot = np.where(faded, np.clip(slot_gap / delta, CLEARANCE_FLOOR, 1.0), 1.0)
        fade, fade_gradient, fade_rate = slot_fade(
            np.where(faded[..., None], offset - slots, 0.0), relative, gains.slot_fade_radius
        )
        stretch = at_slot + (1.0 - at_slot) * fade  # σ_s ≤ σ ≤ 1; 1 where not faded
        stretch_gradient = (1.0 - at_slot)[..., None] * fade_gradient
        stretch_rate = (1.0 - at_slot)[..., None] * fade_rate
        g_over = (clearance / stretch**2)[..., None]
        argument = clearance / stretch
        jacobian = normal / stretch[..., None] - g_over * stretch_gradient
        gradient_along = np.sum(stretch_gradient * relative, axis=-1, keepdims=True)
        curvature = (
            curvature / stretch[..., None]
            - (normal * gradient_along + stretch_gradient * along) / stretch[..., None] ** 2
            - g_over * stretch_rate
            + 2.0 * g_over / stretch[..., None] * stretch_gradient * gradient_along
        )
    value, first, second = barrier_derivatives(argument, gains, detection)
    mask = np.asarray(valid, dtype=bool)
    value, first, second = (np.where(mask, x, 0.0) for x in (value, first, second))
    gradient = first[..., None] * jacobian
    # d/dt ∇β(ĝ) = β'' G (Gᵀṙ) + β' (∇²ĝ) ṙ
    jacobian_along = np.sum(jacobian * relative, axis=-1, keepdims=True)
    rate = second[..., None] * jacobian * jacobian_along + first[..., None] * curvature
    geometry = (normal, distance, clearance, along[..., 0], normal_rate)
    return value.sum(axis=1), gradient.sum(axis=1), rate.sum(axis=1), geometry


def braking_throttle(sigma, sigma_rate, geometry, valid, gains):
    """The braking governor λ ∈ (0, 1] and its rate λ̇ (N, 1) (module docstring, "Braking governor").

    Args:
        sigma, sigma_rate: σ(z) and its rate (N, 2). geometry: ``(n, |Δ|, g, ġ, ṅ)`` of every body
            (:func:`barrier_field`). valid: Which bodies count (N, m). gains: :class:`AvoidanceGains` (its
            ``braking_deceleration`` a not None).
    """
    normal, _, clearance, clearance_rate, normal_rate = geometry
    delta = gains.braking_range
    a = gains.braking_deceleration
    floor = CLEARANCE_FLOOR * delta
    # the braking profile acts on the margin-mapped gap h(g) (module docstring, "Safety margin")
    g, g_first, _ = margin_map(clearance, gains.safety_margin, delta)
    g_rate = np.where(clearance > floor, g_first * clearance_rate, 0.0)
    # χ(g): 1 up to D/2, a C¹ smoothstep down to 0 at D (D: braking_range)
    t = np.clip(2.0 * g / delta - 1.0, 0.0, 1.0)
    chi = 1.0 - 3.0 * t**2 + 2.0 * t**3
    chi_rate = np.where((t > 0.0) & (t < 1.0), (-6.0 * t + 6.0 * t**2) * 2.0 / delta, 0.0) * g_rate
    weight = chi / (a * g) ** 2  # χ / v_max⁴, v_max² = a g
    weight_rate = chi_rate / (a * g) ** 2 - 2.0 * chi * g_rate / (a**2 * g**3)
    k_e = gains.approach_rate
    closing = k_e * np.sum(sigma[:, None, :] * normal, axis=-1)  # c_j = k_e σ·n_j > 0: the correction closes on j
    closing_rate = k_e * (
        np.sum(sigma_rate[:, None, :] * normal, axis=-1) + np.sum(sigma[:, None, :] * normal_rate, axis=-1)
    )
    mask = np.asarray(valid, dtype=bool)
    positive = np.where(mask, np.maximum(closing, 0.0), 0.0)
    ratio = np.sum(weight * positive**4, axis=1)
    ratio_rate = np.sum(weight_rate * positive**4 + 4.0 * weight * positive**3 * closing_rate, axis=1)
    throttle = (1.0 + ratio) ** -0.25
    throttle_rate = -0.25 * (1.0 + ratio) ** -1.25 * ratio_rate
    return throttle[:, None], throttle_rate[:, None]


def avoidance_terms(
    q: NDArray,
    nu: NDArray,
    target: NDArray,
    target_velocity: NDArray,
    target_acceleration: NDArray,
    centres: NDArray,
    centre_velocities: NDArray,
    contact: NDArray,
    valid: NDArray,
    gains: AvoidanceGains,
    params: RobotParams,
    detection: NDArray | None = None,
    slots: NDArray | None = None,
):
    """γ = −M^{1/2}ν*, γ̇, z = e + ∇Φ, Φ and ∂Ψ/∂q of the law (module docstring).

    Args:
        q, nu: Followers' poses (N, 3) and body velocities (N, 2).
        target, target_velocity, target_acceleration: p*, ṗ*, p̈* (N, 2).
        centres, centre_velocities: The bodies each follower avoids, world frame (N, m, 2) (m: bodies per row).
        contact: Centre distance at contact R_i + R_j (N, m) (m). valid: Which bodies count (N, m) (bool).
        gains: :class:`AvoidanceGains`. params: Nominal robot parameters.
        detection: δ per body (N, m) (default: ``gains.detection_distance`` for all).
        slots: Per body, the relative position p_i − c_j (world frame, (N, m, 2)) at which its barrier fades out
            (module docstring, "Slot fade"; needs ``gains.slot_fade_radius``); NaN rows and None: not faded.

    Returns:
        ``(γ (N, 2), γ̇ (N, 2), z (N, 2), Φ (N,), ∂Ψ/∂q (N, 2, 3))``.
    """
    d, rate, radius = params.d, gains.approach_rate, gains.approach_radius
    theta = q[..., 2]
    p_dot = point_velocity(theta, nu, d)
    potential, gradient, gradient_rate, geometry = barrier_field(
        q[..., :2], p_dot, centres, centre_velocities, contact, valid, gains, detection, slots
    )
    z = q[..., :2] - target + gradient
    z_rate = p_dot - target_velocity + gradient_rate
    saturated, saturated_rate = saturation(z, z_rate, radius)
    if gains.braking_deceleration is not None:
        throttle, throttle_rate = braking_throttle(saturated, saturated_rate, geometry, valid, gains)
        saturated, saturated_rate = throttle * saturated, throttle * saturated_rate + throttle_rate * saturated
    wanted = target_velocity - rate * saturated
    wanted_rate = target_acceleration - rate * saturated_rate
    gamma, gamma_rate = momentum_shift(theta, nu[..., 1], wanted, wanted_rate, params)
    return gamma, gamma_rate, z, potential, position_jacobian(theta.shape)


def avoidance_input(
    q: NDArray,
    nu: NDArray,
    target: NDArray,
    target_velocity: NDArray,
    target_acceleration: NDArray,
    centres: NDArray,
    centre_velocities: NDArray,
    contact: NDArray,
    valid: NDArray,
    gains: AvoidanceGains,
    params: RobotParams,
    nominal_damping: ArrayLike = 0.0,
    detection: NDArray | None = None,
    slots: NDArray | None = None,
) -> NDArray[np.float64]:
    """The input u = [u1, u2] (N, N·m) of the law, shape (N, 2) (arguments: :func:`avoidance_terms`)."""
    gamma, gamma_rate, z, _, jacobian = avoidance_terms(
        q,
        nu,
        target,
        target_velocity,
        target_acceleration,
        centres,
        centre_velocities,
        contact,
        valid,
        gains,
        params,
        detection,
        slots,
    )
    force = gains.position_weight * z
    return passivity_based_input(
        q, nu, gamma, gamma_rate, jacobian, force, gains.damping_matrix, params, nominal_damping
    )


def _terms_at_rest(q, nu, target, target_velocity, centres, contact, valid, gains, params, detection, slots):
    """:func:`avoidance_terms` with no target acceleration and every body at rest: ν*, hence Ĥ and ȳ, needs neither
    (only ν̇* does)."""
    zeros = np.zeros_like(target_velocity)
    return avoidance_terms(
        q, nu, target, target_velocity, zeros, centres, np.zeros_like(centres), contact, valid, gains, params,
        detection, slots,
    )  # fmt: skip


def avoidance_storage(
    q: NDArray,
    nu: NDArray,
    target: NDArray,
    target_velocity: NDArray,
    centres: NDArray,
    contact: NDArray,
    valid: NDArray,
    gains: AvoidanceGains,
    params: RobotParams,
    detection: NDArray | None = None,
    slots: NDArray | None = None,
) -> NDArray[np.float64]:
    """Follower i's Ĥ_i = ½ȳᵀMȳ + k_p(½|e|² + Φ_i) with every body of its rows in Φ_i, shape (N,).

    ν* does not depend on the bodies' velocities (only ν̇* does), so none are needed. The joint storage S of the
    module docstring is the sum of these with each robot pair counted once (:func:`pair_barrier`).
    """
    gamma, _, z, potential, _ = _terms_at_rest(
        q, nu, target, target_velocity, centres, contact, valid, gains, params, detection, slots
    )
    error = q[..., :2] - target
    shaped = gains.position_weight * (0.5 * np.sum(error * error, axis=-1) + potential)
    return storage_function(nu, gamma, shaped, params)


def avoidance_output(
    q: NDArray,
    nu: NDArray,
    target: NDArray,
    target_velocity: NDArray,
    centres: NDArray,
    contact: NDArray,
    valid: NDArray,
    gains: AvoidanceGains,
    params: RobotParams,
    detection: NDArray | None = None,
    slots: NDArray | None = None,
) -> NDArray[np.float64]:
    """The passive output ȳ = ν − ν*, shape (N, 2)."""
    gamma = _terms_at_rest(q, nu, target, target_velocity, centres, contact, valid, gains, params, detection, slots)[0]
    return passive_output(nu, gamma, params)


class AvoidanceFollower(ObservationPolicy):
    """The avoidance law on :mod:`pbc_envs.formation_v1` follower observations (module docstring, "In the env").

    Args:
        mode: The env's mode. n_neighbours, n_obstacles: Rows of the sensing block (the env's ``max_neighbours``,
            ``max_obstacles``), each >= 0.
        params, action_limits, gains, nominal_damping: As :class:`~baselines.policy.ObservationPolicy`; ``gains`` an
            :class:`AvoidanceGains` (defaults if None).

    The observation is ``[own block, sensing block, ν̇_L, leader block]`` (``follower_observation="leader_state"``).
    """

    gains_class = AvoidanceGains

    def __init__(
        self,
        mode: str,
        n_neighbours: int,
        n_obstacles: int,
        params: RobotParams | None = None,
        action_limits: ArrayLike = ACTION_LIMITS,
        gains: AvoidanceGains | None = None,
        nominal_damping: ArrayLike = 0.0,
    ) -> None:
        super().__init__(params, action_limits, gains, nominal_damping)
        formation_v0.check_mode(mode)
        for name, value in (("n_neighbours", n_neighbours), ("n_obstacles", n_obstacles)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
                raise ValueError(f"{name} must be an integer >= 0 (sensing rows), got {value!r}")
        self.mode = mode
        self.n_neighbours, self.n_obstacles = int(n_neighbours), int(n_obstacles)
        self.own_dim = tasks.STABILIZE_OBS_DIM if mode == "stabilize" else tasks.TRACK_OBS_DIM
        self.sensing_dim = formation_v1.SENSING_ROW_DIM * (self.n_neighbours + self.n_obstacles)
        self.observation_dim = (
            self.own_dim + self.sensing_dim + formation_v0.LEADER_ACCELERATION_DIM + formation_v0.LEADER_BLOCK_DIM
        )

    def split(self, observation: NDArray):
        """``(q, ν, p*, ṗ*, p̈*, centres, velocities, contact, valid), shaping`` of a batch of observations (N, dim):
        the arguments of :func:`avoidance_input` and its keyword arguments ``detection`` (δ per body;
        ``keep_slots``: the leader's row, told by its centre matching the leader block's, gets
        ``min(δ, |r_i| − contact)``; else None) and ``slots`` (``slot_fade_radius``: the leader's row fades out at
        the follower's offset r_i, NaN elsewhere; else None)."""
        obs = np.asarray(observation, dtype=np.float64)
        q = np.stack([obs[:, 0], obs[:, 1], np.arctan2(obs[:, 3], obs[:, 2])], axis=-1)
        nu = obs[:, 4:6]
        relative, leader_nu, offsets = formation_v0.split_leader_block(obs)
        leader_theta = tasks.wrap_angle(q[:, 2] + relative[:, 2])
        d = self.params.d
        target = q[:, :2] + relative[:, :2] + offsets[:, :2]
        velocity = point_velocity(leader_theta, leader_nu, d)
        acceleration = point_acceleration(leader_theta, leader_nu, formation_v0.leader_acceleration(obs), d)
        rows = obs[:, self.own_dim : self.own_dim + self.sensing_dim].reshape(
            len(obs), -1, formation_v1.SENSING_ROW_DIM
        )
        cos, sin = np.cos(q[:, 2])[:, None], np.sin(q[:, 2])[:, None]
        world = np.stack([cos * rows[..., 0] - sin * rows[..., 1], sin * rows[..., 0] + cos * rows[..., 1]], axis=-1)
        centres = q[:, None, :2] + world
        contact = np.hypot(world[..., 0], world[..., 1]) - rows[..., 2]
        valid = rows[..., 3] > 0.5
        robots = np.arange(rows.shape[1]) < self.n_neighbours
        # No velocities are sensed: every robot is taken to move with the leader (ċ_j = ṗ_L), obstacles rest.
        velocities = np.where(robots[None, :, None], velocity[:, None, :], 0.0)
        leader = q[:, None, :2] + relative[:, None, :2]
        is_leader = robots[None, :] & valid & (np.hypot(*np.moveaxis(centres - leader, -1, 0)) < LEADER_MATCH)
        shaping: dict[str, NDArray | None] = {"detection": None, "slots": None}
        if self.gains.keep_slots:
            slot_gap = np.hypot(offsets[:, 0], offsets[:, 1])[:, None] - contact
            delta = self.gains.detection_distance
            shaping["detection"] = np.where(is_leader, np.clip(slot_gap, CLEARANCE_FLOOR * delta, delta), delta)
        if self.gains.slot_fade_radius is not None:
            shaping["slots"] = np.where(is_leader[..., None], offsets[:, None, :2], np.nan)
        return (q, nu, target, velocity, acceleration, centres, velocities, contact, valid), shaping

    def predict_ahead(self, parts: tuple, horizon: float) -> tuple:
        """The law's arguments (:meth:`split`'s first part) with every sensed body moved to where it will be
        relative to the follower ``horizon`` seconds ahead (module docstring, "delay prediction"): the follower's own
        pose advanced at constant ν (:func:`~baselines.sampled_data.advance_moving_frame`), every sensed robot by
        τṗ_L + ½τ²p̈_L (the leader's observed velocity and acceleration), obstacles at rest; the bodies are then
        placed at the follower's observed position plus that predicted offset. The follower's pose, ν, its target
        and every velocity are as observed (so the formation error is not predicted)."""
        q, nu, target, velocity, acceleration, centres, velocities, contact, valid = parts
        if horizon == 0.0:
            return parts
        q_ahead, _ = advance_moving_frame(q, nu, np.zeros_like(nu), self.params, horizon, PREDICTION_SUBSTEPS)
        shift = horizon * velocity + 0.5 * horizon**2 * acceleration
        robots = (np.arange(centres.shape[1]) < self.n_neighbours)[None, :, None]
        centres_ahead = centres + np.where(robots, shift[:, None, :], 0.0)
        centres_relative = q[:, None, :2] + (centres_ahead - q_ahead[:, None, :2])
        return q, nu, target, velocity, acceleration, centres_relative, velocities, contact, valid

    def control(self, observation: NDArray) -> NDArray[np.float64]:
        parts, shaping = self.split(observation)
        (q, nu, target, velocity, acceleration, centres, velocities, contact, valid) = self.predict_ahead(
            parts, self.gains.prediction_horizon
        )
        return avoidance_input(
            q,
            nu,
            target,
            velocity,
            acceleration,
            centres,
            velocities,
            contact,
            valid,
            self.gains,
            self.params,
            self.nominal_damping,
            **shaping,
        )

    def storage(self, observation: NDArray) -> NDArray[np.float64]:
        (q, nu, target, velocity, _, centres, _, contact, valid), shaping = self.split(observation)
        return avoidance_storage(q, nu, target, velocity, centres, contact, valid, self.gains, self.params, **shaping)

    def output(self, observation: NDArray) -> NDArray[np.float64]:
        (q, nu, target, velocity, _, centres, _, contact, valid), shaping = self.split(observation)
        return avoidance_output(q, nu, target, velocity, centres, contact, valid, self.gains, self.params, **shaping)


class AvoidanceLeader(ObservationPolicy):
    """The avoidance law as the leader's: its reference point (or the origin) as the target, the env's static
    obstacles as the bodies (module docstring, "An avoiding leader").

    Args:
        mode: The env's mode (``"track"``: the target is the reference of the leader's observation; ``"stabilize"``:
            the origin, at rest).
        obstacles: The obstacles ``(x, y, ρ)``: an array (k, 3) shared by every observation row, (N, k, 3) one per
            row (a vector env's formations), or a callable returning either (read at every call: seeded obstacles
            change at reset). :meth:`baselines.pbc_formation.PBCFormation.for_env` binds the env's
            ``obstacle_array``; a vector env's ``obstacles`` are bound with ``functools.partial(getattr, envs,
            "obstacles")``.
        radius: The leader's body radius (m).
        params, action_limits, gains, nominal_damping: As :class:`AvoidanceFollower`.

    The observation is the leader's own (formation_v0's single-robot observation: 20 entries in track mode, 8 in
    stabilize mode).
    """

    gains_class = AvoidanceGains

    def __init__(
        self,
        mode: str,
        obstacles: ArrayLike | Callable[[], ArrayLike],
        radius: float,
        params: RobotParams | None = None,
        action_limits: ArrayLike = ACTION_LIMITS,
        gains: AvoidanceGains | None = None,
        nominal_damping: ArrayLike = 0.0,
    ) -> None:
        super().__init__(params, action_limits, gains, nominal_damping)
        formation_v0.check_mode(mode)
        if not (isinstance(radius, int | float | np.floating) and np.isfinite(radius) and radius > 0):
            raise ValueError(f"radius must be a finite leader body radius > 0 (m), got {radius!r}")
        if not callable(obstacles):
            obstacles = formation_v1.validate_obstacles(obstacles) if np.ndim(obstacles) != 3 else obstacles
        self.mode = mode
        self.obstacles = obstacles
        self.radius = float(radius)
        self.observation_dim = tasks.TRACK_OBS_DIM if mode == "track" else tasks.STABILIZE_OBS_DIM

    def obstacle_rows(self, n: int) -> NDArray[np.float64]:
        """The obstacles of each of n observation rows, (n, k, 3)."""
        rows = np.asarray(self.obstacles() if callable(self.obstacles) else self.obstacles, dtype=np.float64)
        if rows.ndim == 2 and rows.shape[-1] == 3:
            return np.broadcast_to(rows, (n,) + rows.shape)
        if rows.ndim == 3 and rows.shape[0] == n and rows.shape[-1] == 3:
            return rows
        raise ValueError(
            f"AvoidanceLeader.obstacles must give (k, 3) or ({n}, k, 3) rows (x, y, radius) for {n} observations, "
            f"got shape {rows.shape}"
        )

    def split(
        self, observation: NDArray
    ) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray]:
        """``(q, ν, p*, ṗ*, p̈*, centres, velocities, contact, valid)`` of a batch of leader observations: the
        arguments of :func:`avoidance_input`."""
        obs = np.asarray(observation, dtype=np.float64)
        d = self.params.d
        if self.mode == "track":
            q, nu, q_d, nu_d, nu_dot_d = split_track_observation(obs)
            target = q_d[:, :2]
            velocity = point_velocity(q_d[:, 2], nu_d, d)
            acceleration = point_acceleration(q_d[:, 2], nu_d, nu_dot_d, d)
        else:
            q, nu, _, _ = split_stabilize_observation(obs)
            target = velocity = acceleration = np.zeros((len(obs), 2))
        rows = self.obstacle_rows(len(obs))
        centres = rows[..., :2]
        contact = rows[..., 2] + self.radius
        valid = np.ones(contact.shape, dtype=bool)
        return q, nu, target, velocity, acceleration, centres, np.zeros_like(centres), contact, valid

    def control(self, observation: NDArray) -> NDArray[np.float64]:
        return avoidance_input(*self.split(observation), self.gains, self.params, self.nominal_damping)

    def storage(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, target, velocity, _, centres, _, contact, valid = self.split(observation)
        return avoidance_storage(q, nu, target, velocity, centres, contact, valid, self.gains, self.params)

    def output(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, target, velocity, _, centres, _, contact, valid = self.split(observation)
        return avoidance_output(q, nu, target, velocity, centres, contact, valid, self.gains, self.params)
