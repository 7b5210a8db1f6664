# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Open-loop against shaped line-pressure profiles, on three model variants
#
# **Question:** does a shaped (optimal) line-pressure command beat constant
# pressures and the open-loop profiles of `controllers/` on engagement time and
# clonk, and does its advantage survive backlash?
#
# Every profile is evaluated three ways:
#
# * **no-backlash**: one run; after lock-up the model is linear and its clonk deterministic;
# * **backlash**: an ensemble of runs with the line pressure scaled by `1 + k 1e-5`; the
#   post-lockup rattle is chaotic, so the row is the ensemble's mean and standard error;
# * **backlash-damped**: the same ensemble with damped gear and dog-tooth contacts
#   (`models/reference_damped_contacts.toml`).
#
# **Quick settings.** `dctctrl compare` evaluates 16 profiles (six constants, four open-loop
# profiles and the six optima of the front) with 16-run ensembles
# (528 engagements, about 7 minutes on two cores). Here: the quick set (constant 2
# and 5 MPa, the `two_level` profile of `controllers/`, the fastest optimum of the
# shipped front) with ensembles of 2 runs: 20 engagements, about half a minute on
# two idle cores. Two runs give only a rough standard error: rerun with the defaults,
# `dctctrl.compare("reference")`, before drawing conclusions about backlash. More
# profiles go in the second argument, e.g. `dctctrl.compare("reference", ["ramp", "step"])`.

# %%
import dctctrl

cmp = dctctrl.compare("reference", quick=True, neighbours=2,
                      variants=("no-backlash", "backlash", "backlash-damped"), progress=False)
cols = cmp.columns()
print(f"{'profile':22s} {'variant':16s} {'time [ms]':>9s} {'clonk [rad/s]':>14s} {'SEM':>7s}")
for name, variant, t, c, sem in zip(cols["name"], cols["variant"], cols["engagement_time [s]"],
                                    cols["clonk_max [rad/s]"], cols["clonk_sem [rad/s]"]):
    print(f"{name:22s} {variant:16s} {1e3 * t:9.2f} {c:14.3f} {'' if sem is None else f'{sem:7.3f}'}")

# %% [markdown]
# ## The engagement-time / clonk plane
#
# One panel per variant. Lower is quieter, left is faster; error bars are one
# standard error of the ensemble mean.

# %%
fig = cmp.plot("plane")

# %% [markdown]
# ## The pressure traces
#
# The line-pressure command and the apply and release chamber pressures of each
# profile's no-backlash run, to lock-up and 10 ms beyond.

# %%
fig = cmp.plot("pressures")

# %% [markdown]
# ## Does the optimum's advantage survive backlash?
#
# Without backlash the optimum is compared with the constant pressures directly.
# On each ensemble it is compared with the constant pressures that engage no
# faster: the margin is the constant's mean less the optimum's, in combined
# standard errors, and above 2 the optimum is significantly quieter.

# %%
rows = {(r["name"], r["variant"]): r for r in cmp.rows}
opt = next(r["name"] for r in cmp.rows if r["kind"] == "optimal")
for c in ("constant_2MPa", "constant_5MPa"):
    a, b = rows[(opt, "no-backlash")], rows[(c, "no-backlash")]
    print(f"no backlash: {opt} {1e3 * a['engagement_time_s']:.1f} ms, {a['clonk_max_rad_s']:.3f} rad/s against "
          f"{c} {1e3 * b['engagement_time_s']:.1f} ms, {b['clonk_max_rad_s']:.3f} rad/s")
for check in cmp.summary()["backlash_checks"]:
    near = check["nearest"]
    print(f"{check['variant']}: {check['name']} {check['clonk_max_rad_s']:.3f} +- {check['clonk_sem_rad_s']:.3f} "
          f"rad/s; nearest slower constant {near['name']} {near['clonk_max_rad_s']:.3f} rad/s, "
          f"margin {near['margin_se']:+.1f} SE")
