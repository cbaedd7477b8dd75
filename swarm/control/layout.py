"""The layout of the packed arrays the flight controllers' kernels share, named once:
the drone's state ``x``, the gains vector ``g (N_GAINS,)``, the controller state ``c
(N_CSTATE,)``, the reference row ``(N_REF,)`` and the inner loops' target ``(TARGET,)``.

Every kind reads the common head (kind, outer loop, the LADRC and PD channel gains,
the position observer); a kind with parameters or state of its own lays them out in the
free regions from ``G_X`` and ``S_X`` (in its own module, by names relative to these).
"""

# The drone's state as the kernels read it (swarm.model.dynamics' layout).
X_X, X_Y, X_Z, X_VX, X_VY, X_VZ = range(6)  # position [m], velocity [m/s], world frame
X_THETA, X_PHI, X_PSI, X_DTHETA, X_DPHI, X_DPSI = range(6, 12)  # angles [rad], rates

# Packed gain vector layout (per drone).
G_KIND, G_POS_KP, G_POS_KD, G_TILT = 0, 1, 2, 3
G_CH = 4  # channel c in (z, theta, phi, psi) at G_CH + 5 c: [wc, b0, l1, l2, l3]
G_WC_Z = G_CH  # the altitude channel's controller bandwidth
G_B0_Z, G_B0_THETA, G_B0_PHI, G_B0_PSI = (G_CH + 5 * c + 1 for c in range(4))  # each b0
G_GFF, G_TILTCOMP, G_PD_KP, G_PD_KD, G_PD_ERR = 24, 25, 26, 27, 28
G_POS_OBS = 29  # position observer on (0/1), then its l1, l2, l3
G_SLOT = 33  # a registered kind: its drone's slot (swarm.control.kinds.claim_slots)
G_COMMAND = 34  # what commands the drone: one of the CMD_* below
G_X = 35  # the other kinds' own parameters, G_X .. N_GAINS - 1 (laid out by each kind)
N_GAINS = 65

# Controller state layout (per drone): 4 observers of 3, 4 previous errors, omega_sum.
S_PREV_ERR, S_WSUM = 12, 16
S_POS_OBS = 17  # x and y observers of 3 (only with the position observer)
S_ACC = 23  # the commanded acceleration (3) [m/s^2] of the last sample (what neighbours read)
S_X = 26  # the other kinds' own state, S_X .. S_CMD - 1 (laid out by each kind)
S_CMD = 50  # an external command (4), as G_COMMAND says
N_CSTATE = 54

# What commands a drone (g[G_COMMAND]), for a policy that flies it (swarm.env):
CMD_REFERENCE = 0  # its reference row, through the whole cascade (every engine's default)
CMD_ATTITUDE = 1  # c[S_CMD:S_CMD + 4]: thrust u1 [N] and pitch, roll, yaw targets [rad]
CMD_ROTORS = 2  # c[S_CMD:S_CMD + 4]: the rotor speeds [rad/s] (no controller at all)

# Reference layout (per drone, per tick): position, velocity, acceleration, yaw.
R_X, R_Y, R_Z, R_VX, R_VY, R_VZ, R_AX, R_AY, R_AZ, R_YAW = range(10)
N_REF = 10

# The inner loops' target (what the outer loop asks of them).
T_Z, T_DZ, T_DDZ, T_THETA, T_PHI, T_PSI = range(6)
TARGET = 6
