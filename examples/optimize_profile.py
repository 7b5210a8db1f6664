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
# # Optimise a line-pressure profile
#
# **Question:** at the engagement time of a constant 5 MPa line pressure, how much
# quieter can a shaped pressure command make the synchronizer engagement, and why?
#
# "Quieter" is the clonk metric: the RMS of the propeller-shaft element speeds,
# band-passed to 300-5000 Hz, over the 100 ms after lock-up (the largest element).
#
# **Quick settings.** Computing the front, `dctctrl.optimize("reference")`, takes
# several minutes on two cores. This notebook reads the front that `dctctrl optimize`
# computed for the reference model and that ships in `controllers/optimal/reference/`
# (`dctctrl.saved_front`), and re-simulates one of its points; the whole notebook
# runs in well under a minute. `dctctrl.optimize("reference", max_time=0.032)`
# recomputes one point (a minute or two).

# %%
import matplotlib.pyplot as plt
import numpy as np

import dctctrl

front = dctctrl.saved_front("reference")
cols = front.columns()
for bound, t, clonk, ok in zip(cols["max_time_s"], cols["engagement_time_s"], cols["clonk_max_rad_s"],
                               cols["verified"]):
    print(f"bound {1e3 * bound:7.2f} ms: engages in {1e3 * t:6.2f} ms, clonk {clonk:.3f} rad/s, verified {ok}")

# %% [markdown]
# ## The front
#
# Each point is the minimum clonk for an engagement-time bound (one bound at each
# constant pressure's engagement time), re-simulated on the full hybrid simulator
# and marked verified when the optimiser's prediction agrees within 2 % (time) and
# 10 % (clonk). The grey squares are the constant pressures.

# %%
fig = front.plot()

# %% [markdown]
# ## One point against constant 5 MPa
#
# The verified point nearest constant 5 MPa's engagement time, and constant 5 MPa
# itself, simulated with the same model and solver settings.

# %%
five = dctctrl.simulate("reference", "5MPa")
i = front.nearest(five.engagement_time_s)
shaped = dctctrl.simulate("reference", front.profile(i))
for name, r in (("constant 5 MPa", five), ("optimal", shaped)):
    s = r.summary()
    print(f"{name:15s} engagement {1e3 * s['engagement_time_s']:6.2f} ms, clonk {s['clonk']['max_rad_s']:.3f} rad/s, "
          f"lock-up impulse {s['lockup_impulse_nms']:.4f} N m s, slip at lock-up {s['slip_at_lockup_rad_s']:.3f} rad/s")
ratio = shaped.clonk().max_rad_s / five.clonk().max_rad_s
print(f"clonk of the optimum / constant 5 MPa: {ratio:.2f}")

# %% [markdown]
# ## Stage timing and pressures
#
# The shaded bands are the synchronizer stages (free fly, cone wiping, blocking,
# cone lock, ring unblocking, second free fly, dog indexing). The optimal command
# holds 8-11 MPa, about twice the constant's pressure, through synchronisation,
# and ramps down at the regulator's rate limit from about 17 ms on: it engages
# faster than the constant it is compared with (the bound is an upper limit).

# %%
for name, r in (("constant 5 MPa", five), ("optimal", shaped)):
    print(name + ": " + ", ".join(f"{s['name']} {1e3 * (s['end_s'] - s['start_s']):.2f} ms"
                                  for s in r.summary()["stages"] if s["name"] != "engaged"))
fig = shaped.plot("engagement")

# %% [markdown]
# ## Why it is quieter
#
# The clonk is the driveline ringing that the lock-up excites. Below: the
# propshaft element SH2's speed with the rigid-body motion removed, around lock-up
# (t = 0 is lock-up), and the amplitude spectra of the 100 ms after it. The
# optimum reaches lock-up with less slip and half the angular impulse through
# the dog teeth, and its lock-up falls at a phase of the ringing that the
# synchronisation has already set up such that the two partly cancel, so less
# energy is left in the 300-5000 Hz band. That cancellation is a matter of
# timing in the linear (no-backlash) driveline: a few percent of friction or a
# backlash rattle moves it (docs/optimize.md), and `open_loop_vs_shaped.py`
# evaluates the same profiles on the backlash models.

# %%
fig, ax = plt.subplots(figsize=(9, 3.5))
for name, r in (("constant 5 MPa", five), ("optimal", shaped)):
    y = r.signals["omega_SH2"] - r.signals["omega_T"] * r.rigid_ratios["SH2"]
    t = 1e3 * (r.t - r.lockup["t_s"])
    sel = (t > -5) & (t < 20)
    ax.plot(t[sel], y[sel] - y[sel][0], lw=0.8, label=name)
ax.axvline(0, color="k", lw=0.6)
ax.set_xlabel("time since lock-up [ms]")
ax.set_ylabel("SH2 speed, rigid motion removed [rad/s]")
ax.grid(alpha=0.3)
ax.legend()

# %%
fig = shaped.plot("spectra")

# %% [markdown]
# The line-pressure command of the optimum, as a table of knots (TOML: `front.profile(i).to_toml()`),
# loadable by `dctctrl simulate --profile FILE`:

# %%
prof = front.profile(i)
print(np.round(1e3 * np.asarray(prof.times), 2)[:8], "ms ...")
print(np.round(1e-6 * np.asarray(prof.pressures), 2)[:8], "MPa ...")
