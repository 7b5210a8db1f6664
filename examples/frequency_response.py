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
# # Linearised frequency response of the driveline
#
# **Question:** which modes of the driveline lie in the clonk band (300-5000 Hz),
# which components own them, and how strongly do the engine torque, the
# synchronizer torque and the line-pressure command reach the propeller shaft there?
#
# The model is linearised with CasADi's exact Jacobians at the engaged operating
# point (engine 182 rad/s, wheel 40 rad/s, synchronizers locked, every lash in
# contact) into a `control.StateSpace` with named signals. The line-pressure input
# is linearised in the blocking stage, half-way through an engagement at constant
# 2 MPa (`dctctrl.pressure_linear`).
#
# **Quick settings.** None needed: the linear analysis takes a few seconds; the
# Bode plots use 400 frequencies (the command line's `dctctrl bode` uses 801).

# %%
import csv

import matplotlib.pyplot as plt
import numpy as np

import dctctrl
from dctctrl import linear, metrics, params, pressure_linear, report
from dctctrl.powertrain import propshaft_bodies

p = dctctrl.reference()
model, op, ma = linear.analyse(p, "no-backlash")
with open(params.MODELS_DIR / "table1_no_backlash.csv", newline="") as f:
    table1 = [float(row["frequency_hz"]) for row in csv.DictReader(f)]

# %% [markdown]
# ## Table 1: damped natural frequencies and damping ratios
#
# The reference model against the paper's no-backlash column, with the component
# that holds most of each mode's strain energy.

# %%
band = metrics.CLONK_BAND_HZ
print(f"rigid-body modes: {ma.rigid_body_modes}")
print(f"{'mode':>4s} {'paper [Hz]':>10s} {'model [Hz]':>10s} {'dev [%]':>8s} {'zeta [%]':>8s}  dominant")
for k, (m, target) in enumerate(zip(ma.modes, table1), 1):
    mark = "  <- clonk band" if band[0] <= m.frequency_hz <= band[1] else ""
    print(f"{k:4d} {target:10.1f} {m.frequency_hz:10.1f} {100 * (m.frequency_hz / target - 1):+8.3f} "
          f"{100 * m.damping_ratio:8.3f}  {m.dominant}{mark}")

# %% [markdown]
# ## Mode shapes
#
# Real mode-shape amplitude of every body, angles referred to the wheel; the body
# with the largest kinetic energy is red. The four propshaft modes have the
# shapes of a chain of four equal elements between two heavy ends.

# %%
fig = report.plot_mode_shapes(ma, model.body_names)

# %% [markdown]
# ## Bode plots to the propshaft element speeds
#
# From the engine torque `T_e` and the synchronizer torque `T_sync` (engaged
# driveline), and from the line-pressure command `p_L` (blocking stage), to each
# propshaft element speed SH1..SH4, 1 Hz-10 kHz. The shaded band is the clonk band.

# %%
outputs = [f"omega_{b}" for b in propshaft_bodies(p)]
f_hz = np.logspace(0, 4, 400)
resp = {"f_hz": f_hz}
resp.update(linear.frequency_response(linear.linearize(dctctrl.build(p, "no-backlash"), p), ["T_e", "T_sync"],
                                      outputs, f_hz))
resp.update(linear.frequency_response(pressure_linear.linearize_blocking(p, "no-backlash", 2e6), ["p_L"], outputs,
                                      f_hz))
units = {"T_e": "N m", "T_sync": "N m", "p_L": "Pa"}
fig = report.plot_bode(resp, list(units), outputs, None, "reference (no backlash): inputs to propshaft element speeds",
                       units)

# %% [markdown]
# ## Where the clonk band lies
#
# The largest response inside 300-5000 Hz, per input, and the modes it sits on.
# A command or a lock-up that puts energy at these frequencies is heard as clonk.

# %%
in_band = (f_hz >= band[0]) & (f_hz <= band[1])
band_modes = [m for m in ma.modes if band[0] <= m.frequency_hz <= band[1]]
print("modes in the band:", ", ".join(f"{m.frequency_hz:.0f} Hz ({m.dominant})" for m in band_modes))
for inp in units:
    mags = np.array([np.abs(resp[(o, inp)]) for o in outputs])
    k, j = np.unravel_index(np.argmax(mags[:, in_band]), mags[:, in_band].shape)
    print(f"{inp}: peak {mags[k, in_band][j]:.3g} {report.speed_per(units[inp])} at {f_hz[in_band][j]:.0f} Hz "
          f"on {outputs[k]}")

fig, ax = plt.subplots(figsize=(9, 3.5))
ax.semilogx(f_hz, 20 * np.log10(np.abs(resp[("omega_SH2", "T_sync")])), label="T_sync to SH2 speed")
for m in ma.modes:
    ax.axvline(m.frequency_hz, color="0.6", lw=0.6)
ax.axvspan(*band, color="orange", alpha=0.15, label="clonk band")
ax.set_xlabel("frequency [Hz]")
ax.set_ylabel("magnitude [dB re 1 (rad/s)/(N m)]")
ax.grid(which="both", alpha=0.3)
ax.legend()
