# The departures ledger: every place this implementation fills in or departs from the paper.
#
# One entry per departure:
#   id:          a short name (`afterstate report` prints it under the tables whose runs it applies to)
#   paper:       what the paper says, with its section, equation or table
#   here:        what this project does instead (or fills in where the paper says nothing)
#   why:         the reason
#   key / value: the config key and this project's default (null: no key, the paper's form is not built)
#   paper_value: the key's value that selects the paper's form (null: not built, or the paper gives none)
#   fills_in:    true where the paper gives no value at all (then any value of the key is this project's choice)
#   applies:     flat config keys -> the values for which the entry applies (all must match; absent: any run)
#   unless:      flat config keys -> values for which it does not apply
#   measured:    the measured effect (a BENCHMARKS.md section) or "not measured"
# A run has a departure active when `applies` matches, `unless` does not, and either the entry has
# no paper_value or its key is not at the paper's value (afterstate_rl/departures.py).
#
# paper_table4: Table 4's values (appendix D.1) per task family, for the presets named for the
# paper (tests/test_departures.py): a key such a preset sets must hold the paper's value, or the
# ledger must list it.

paper_table4:
  Pendulum-v1: {total_steps: 1000000, num_envs: 16, max_episode_steps: 100, actor_lr: 0.001, critic_lr: 0.001,
                batch_size: 256, buffer_size: 500000, gamma: 0.99}
  mujoco: {total_steps: 10000000, num_envs: 16, max_episode_steps: 1000, actor_lr: 0.001, critic_lr: 0.001,
           batch_size: 256, buffer_size: 500000, gamma: 0.99}
  afterstate_rl/PaintGym-v0: {total_steps: 2500000, num_envs: 16, max_episode_steps: 50, actor_lr: 0.0001, critic_lr: 0.001,
                              batch_size: 256, buffer_size: 500000, gamma: 0.99}
  afterstate_rl/RecSim-v0: {total_steps: 1000000, num_envs: 16, max_episode_steps: 20, actor_lr: 0.0001, critic_lr: 0.001,
                            batch_size: 256, buffer_size: 500000, gamma: 0.99}

departures:
  - id: imagined-termination-known
    paper: "Eq. 2 and 3 bootstrap V′ at every imagined next state; no termination function is assumed (§4)"
    here: "imagined next states that the task's hand-written health check calls terminal get V′ = 0 (targets) and no V term (actor)"
    why: "without it V must learn that fallen afterstates are worth 0 from (1 − d₁) alone, which imagined falls never see"
    key: imagined_termination
    value: known
    paper_value: value
    applies: {algo: [as-sac, as-td3, as-ddpg, mbpo-as], imagined_termination: [known]}
    unless: {env: [Pendulum-v1, afterstate_rl/PaintGym-v0, afterstate_rl/RecSim-v0]}  # no health check: nothing is masked
    measured: "Hopper-v5, CPU budget, 3 seeds: known 1708 ± 556, learned 2102 ± 984, value (the paper's) 737 ± 161 final return (docs/benchmarks/mujoco.md, Imagined termination); Walker2d-v5, 3 seeds: known 601 ± 458 final, 320 ± 142 late mean, learned 526 ± 268 and 349 ± 29 (within one std), value (the paper's) 202 ± 88 and 207 ± 17"

  - id: imagined-termination-learned
    paper: "Eq. 2 and 3 bootstrap V′ at every imagined next state; no termination function is assumed (§4)"
    here: "a classifier P(d | s₁), trained with the world model on the replayed terminal flags, masks V′ (targets) and the actor's V term where it calls s₁ terminal; the default on an env without a known termination function"
    why: "what the known function does, for an env whose health check no one wrote"
    key: imagined_termination
    value: learned
    paper_value: value
    applies: {algo: [as-sac, as-td3, as-ddpg], imagined_termination: [learned]}
    measured: "Hopper-v5, CPU budget, 3 seeds: final return 2102 ± 984 against known 1708 ± 556 and value 737 ± 161; held-out recall 0.94 on the policy's states, 0.99 on random play; Walker2d-v5: 526 ± 268 final, 349 ± 29 late mean against known 601 ± 458 and 320 ± 142 (docs/benchmarks/mujoco.md)"

  - id: delta-state-dynamics
    paper: "D.2: the dynamics model is an autoencoder that reconstructs the next state s₁ (decoder output = state size), MSE"
    here: "the same encoder-decoder predicts the normalised change Δs = s₁ − s from normalised inputs (running statistics); dynamics_target selects s₁ for the actor-critics and for AS-DQN's candidate model (its user part)"
    why: "a residual target is the usual choice for MLP dynamics models (PETS, MBPO) and keeps small steps learnable"
    key: dynamics_target
    value: delta
    paper_value: next_state
    applies: {algo: [as-sac, as-td3, as-ddpg, as-dqn], models: [learned]}
    unless: {env: [afterstate_rl/PaintGym-v0]}
    measured: "Pendulum-v1, CPU budget, AS-SAC, 5 seeds each from one commit: Δs -175.6 ± 17.2 final, s₁ (the paper's) -176.0 ± 17.6; early area -718.7 ± 30.2 against -738.1 ± 77.6; -200 at 4602 ± 801 env steps in both (docs/benchmarks/pendulum.md); RecSim, AS-DQN, 200K steps, 4 seeds: Δu 13.83 ± 0.06 clicks, u₁ 13.73 ± 0.15 (docs/benchmarks/recsim.md); not measured on MuJoCo"

  - id: update-ratio
    paper: "Table 4 gives no update ratio; D says a MuJoCo or Pendulum seed takes about 1 hour"
    here: "one update per vector step of the 16 envs (updates_per_step 0.0625 per env step) in the Table 4 presets (Pendulum, MuJoCo, RecSim); 1 per env step in the Pendulum CPU cut"
    why: "an inference from the stated wall time, not a paper value; it drives every MuJoCo and Pendulum comparison with Tables 1-3"
    key: updates_per_step
    value: 1.0
    paper_value: null
    fills_in: true
    applies: {env: [Pendulum-v1, Ant-v5, HalfCheetah-v5, Hopper-v5, Humanoid-v5, Pusher-v5, Reacher-v5, Swimmer-v5, Walker2d-v5,
                    afterstate_rl/RecSim-v0]}
    unless: {algo: [mbpo, mbpo-as]}
    measured: "not measured"

  - id: warmup-steps
    paper: "Table 4 and D.1 give no random warm-up"
    here: "uniform random actions for warmup_steps env steps before the first update (10,000 in the Pendulum and RecSim Table 4 presets, 25,000 in MuJoCo's)"
    why: "the usual start of SAC/TD3/DDPG (Haarnoja et al., Fujimoto et al.)"
    key: warmup_steps
    value: 1000
    paper_value: null
    fills_in: true
    measured: "not measured"

  - id: model-learning-rate
    paper: "Table 4 gives the actor and critic learning rates, not the models'"
    here: "the world models train with Adam at model_lr 1e-3, the critic's rate"
    why: "the critic's rate is the nearest value the paper gives"
    key: model_lr
    value: 0.001
    paper_value: null
    fills_in: true
    applies: {algo: [as-sac, as-td3, as-ddpg, as-dqn]}
    measured: "not measured"

  - id: recsim-masked-interest-update
    paper: "C.1: a click applies Δ(e_u) = (−y|e_u| + y)(1 − e_u) to the whole interest vector e_u"
    here: "with interest_update: category, the update moves only the clicked item's category, as RecSim's interest evolution masks it by the document's topic (the default is C.1's whole vector)"
    why: "RecSim's own user model, and the form of every RecSim result before the key existed"
    key: interest_update
    value: whole
    paper_value: whole
    applies: {env: [afterstate_rl/RecSim-v0]}
    measured: "BENCHMARKS.md, RecSim, 200K steps, 4 seeds: the category form AS-DQN 13.48 ± 0.17, DQN 13.23 ± 0.28; C.1's whole vector AS-DQN 13.83 ± 0.06, DQN 13.41 ± 0.23"

  - id: recsim-unspecified-user
    paper: "C.1 does not give y, the catalogue size M, the candidates K, score_skip or the items' spread"
    here: "interest_step 0.1, catalogue_size, candidates, score_skip and item_spread are this project's (envs/recsim.py)"
    why: "the paper leaves them open"
    key: interest_step
    value: 0.1
    paper_value: null
    fills_in: true
    applies: {env: [afterstate_rl/RecSim-v0]}
    measured: "RecSim, 200K steps, 4 seeds (docs/benchmarks/recsim.md, Fig. 7's ingredients): at y = 1 (interest_step) DQN 14.63 ± 0.15, AS-DQN 14.82 ± 0.47 clicks, against 13.41 ± 0.23 and 13.83 ± 0.06 at y = 0.1; the other values not measured"

  - id: recsim-time-limit-bootstrap
    paper: "C.1: 20-step episodes (Table 4); how their end is treated is not said"
    here: "the 20-step end is a time-limit truncation and is bootstrapped through (the state holds no clock); episode_end terminate makes it a terminal step"
    why: "the usual treatment of a time limit that the state does not show"
    key: episode_end
    value: truncate
    paper_value: null
    fills_in: true
    applies: {env: [afterstate_rl/RecSim-v0]}
    measured: "RecSim, 200K steps, 4 seeds (docs/benchmarks/recsim.md, Fig. 7's ingredients): with a terminal 20th step DQN ends at 10.20 ± 0.17 and AS-DQN at 10.50 ± 0.38 clicks, against 13.41 ± 0.23 and 13.83 ± 0.06 with the time limit; both peak at about 13.6, then decay toward the random recommender (9.85)"

  - id: paint-compositing-decoder
    paper: "D.3: the cVAE decodes every pixel of the next canvas with an MLP from (z, stroke); the renderer is not assumed (§2, §6)"
    here: "the default decoders (model_maps stroke and full) predict a stroke's opacity and colour and composite onto the canvas with the renderer's own rule Ĉ₁ = C(1 − A) + A·k; model_maps mlp is D.3's cVAE as listed (PaperPaintWorldModel)"
    why: "the stroke does not depend on the canvas it lands on; the decoder learns far faster"
    key: model_maps
    value: stroke
    paper_value: mlp
    applies: {env: [afterstate_rl/PaintGym-v0], algo: [as-sac, as-td3, as-ddpg], models: [learned]}
    measured: "PaintGym --small cut, 3 seeds, AR (docs/benchmarks/paint-learning.md, The paper's D.3 world model against this project's): D.3's cVAE with its learned reward 1.226 ± 0.314 final L_T/L_0 (best 0.939 ± 0.041), this project's model 0.568 ± 0.022; held out at 64×64, 1,200 updates, D.3's cVAE 0.0347 next-canvas MSE against 0.0024 (stroke decoder) and 0.0092 (no change); the goal preset (64×64, 16,000 env steps, 3 seeds), the paper's whole form (D.3's cVAE, the ELBO, the learned reward, no f_rew in the actor): 7.089 ± 4.127 final L_T/L_0 (10.13, 1.25, 9.89) against this project's AR form 0.625 ± 0.156"

  - id: paint-d3-stroke-image-encoder
    paper: "D.3's listing also has an a2img_encoder: 1×1 convolutions over 67 planes at half resolution, then Linear layers to 32 features"
    here: "not built: the cVAE of model_maps mlp conditions on the stroke through its Linear stroke embedding (65 → 32) alone"
    why: "the listing names neither that encoder's input nor where its output goes, and the decoder's 64 inputs hold z (32) and one 32-wide condition"
    key: null
    value: null
    paper_value: null
    applies: {env: [afterstate_rl/PaintGym-v0], model_maps: [mlp], models: [learned]}
    measured: "not measured"

  - id: paint-exact-reward
    paper: "D.3: f_rew is a learned network (Learning to Paint's critic architecture)"
    here: "f_rew is the task's exact reward of the predicted canvas (reward_model: exact)"
    why: "the reward is a known function of (C, C₁, I); the learned net rates damaging strokes well above their reward"
    key: reward_model
    value: exact
    paper_value: learned
    applies: {env: [afterstate_rl/PaintGym-v0], algo: [as-sac, as-td3, as-ddpg], models: [learned]}
    measured: "BENCHMARKS.md, The paper's learned reward model (D.3), on the goal preset: every seed collapses (final 1.87 ± 0.55 L_T/L_0)"

  - id: paint-hybrid-objective
    paper: "D.3: the cVAE trains on BCE + KL (the ELBO)"
    here: "the ELBO plus the BCE of the z = 0 prediction (Sohn et al.'s hybrid objective, deterministic form)"
    why: "imagination decodes z = 0, which the ELBO never trains"
    key: model_objective
    value: hybrid
    paper_value: elbo
    applies: {env: [afterstate_rl/PaintGym-v0], algo: [as-sac, as-td3, as-ddpg], models: [learned]}
    measured: "BENCHMARKS.md, The goal run with the cVAE's hybrid objective: AS-DDPG 0.625 ± 0.156 against 1.237 ± 0.441 (ELBO)"

  - id: paint-reward-in-actor
    paper: "Table 2's base form (\"Ours\") has no reward term in the actor's objective"
    here: "the PaintGym presets set reward_in_actor: true (AS-DDPG-AR): the actor ascends f_rew + γV, as every PaintGym result in BENCHMARKS.md was measured"
    why: "the base form paints the canvas over (measured below): the telescoping reward makes V(s, s₁) alone grow the worse C₁ is; the base form is --algo as-ddpg over the preset"
    key: reward_in_actor
    value: false
    paper_value: false
    applies: {env: [afterstate_rl/PaintGym-v0], algo: [as-sac, as-td3, as-ddpg]}
    measured: "PaintGym --small cut, 3 seeds (docs/benchmarks/paint-learning.md, The paper's D.3 world model against this project's): AR 0.568 ± 0.022 final L_T/L_0, the base form 26.782 ± 1.410 (it paints the canvas over: the telescoping reward makes V(s, s₁) grow the worse C₁ is)"

  - id: paint-action-penalty
    paper: "its PaintGym agent (Learning to Paint's DDPG) has no penalty on the actor's output"
    here: "the PaintGym presets set action_penalty 0.01, an L2 penalty on the actor's pre-tanh output"
    why: "keeps the DDPG actor off tanh's saturated bounds"
    key: action_penalty
    value: 0.0
    paper_value: 0.0
    applies: {env: [afterstate_rl/PaintGym-v0]}
    measured: "BENCHMARKS.md, Before the action penalty (saturated actors)"

  - id: paint-unspecified-rl
    paper: "Table 4 gives no target rate, exploration noise, update ratio or warm-up for PaintGym"
    here: "τ 0.001 (Learning to Paint's), exploration σ 0.2, 0.1 updates per env step, 2,560 warm-up env steps in the PaintGym presets"
    why: "the paper leaves them open; τ 0.005 let the single DDPG critic run away at γ 0.99"
    key: tau
    value: 0.005
    paper_value: null
    fills_in: true
    applies: {env: [afterstate_rl/PaintGym-v0]}
    measured: "BENCHMARKS.md, After the PaintGym fixes (τ); the others not measured"

  - id: wgan-discriminator
    paper: "the reward D(C_{t+1}, I) − D(C_t, I) of the prior works (Huang et al. 2019), without D's architecture or training"
    here: "Learning to Paint's: WGAN-GP (λ 10), Adam 3e-4 β (0.5, 0.999), one D step per agent update (on the Ray runtime per update of the model learner, which holds D) on the batch's painted canvases, rewards recomputed at update time from a Polyak target D (τ 1e-3; 1.0 reads the online D)"
    why: "the paper names the reward and leaves D to its prior work"
    key: wgan_target_tau
    value: 0.001
    paper_value: null
    fills_in: true
    applies: {env: [afterstate_rl/PaintGym-v0], reward: [wgan]}
    measured: "not measured"

  - id: mbpo-hopper-settings
    paper: "Fig. 5 compares with MBPO at its original settings (Janner et al. 2019; the cited Hopper config: target entropy −1, rollout schedule [20, 150, 1, 15])"
    here: "configs/mbpo-hopper.yaml keeps SAC's default target entropy −|A| = −3 and the rollout schedule [20, 100, 1, 15]"
    why: "carried from MBPO's port (Xingyu-Lin/mbpo_pytorch) without checking the original's per-task values"
    key: target_entropy
    value: null
    paper_value: -1.0
    applies: {algo: [mbpo, mbpo-as], env: [Hopper-v5]}
    measured: "not measured"

  - id: mbpo-humanoid-settings
    paper: "MBPO's original Humanoid config: rollout schedule ending at length 20 and its own hidden size, refit interval and retain epochs"
    here: "learners.mbpo's Humanoid schedule ends at 25, with the Hopper sizes and intervals"
    why: "carried from MBPO's port"
    key: rollout_schedule
    value: null
    paper_value: null
    applies: {algo: [mbpo, mbpo-as], env: [Humanoid-v5]}
    measured: "not measured"

  - id: ant-observation
    paper: "D.2 sizes Ant's state at 27 dimensions (no contact forces)"
    here: "Ant-v5 observes Gymnasium's default 105 dimensions, contact forces included, unless env_kwargs says otherwise; the paper sweeps (configs/sweeps/mujoco-paper.yaml, mbpo-paper.yaml) pass the paper's 27"
    why: "Gymnasium's v5 default"
    key: env_kwargs
    value: {}
    paper_value: {include_cfrc_ext_in_observation: false}
    applies: {env: [Ant-v5]}
    measured: "not measured"
