<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="ImpedanceController"
  guid="{5776edbe-dc1d-6f68-977a-34dc06828cb3}"
  description="Backstepping impedance controller for a 2-link flexible-joint arm (Jiang &amp; Irie 2020, corrected)"
  version="0.1.0"
  generationTool="flexjoint 0.1.0"
  license="MIT OR Apache-2.0"
  variableNamingConvention="structured"
  numberOfEventIndicators="0">
  <CoSimulation
    modelIdentifier="ImpedanceController"
    canHandleVariableCommunicationStepSize="true"
    canInterpolateInputs="true"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="true"
    providesDirectionalDerivative="true"/>
  <UnitDefinitions>
    <Unit name="rad"><BaseUnit rad="1"/></Unit>
    <Unit name="rad/s"><BaseUnit s="-1" rad="1"/></Unit>
    <Unit name="N"><BaseUnit kg="1" m="1" s="-2"/></Unit>
    <Unit name="N/s"><BaseUnit kg="1" m="1" s="-3"/></Unit>
    <Unit name="Hz"><BaseUnit s="-1"/></Unit>
    <Unit name="N.m"><BaseUnit kg="1" m="2" s="-2"/></Unit>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="kg"><BaseUnit kg="1"/></Unit>
    <Unit name="kg.m2"><BaseUnit kg="1" m="2"/></Unit>
    <Unit name="m/s2"><BaseUnit m="1" s="-2"/></Unit>
    <Unit name="N.m/rad"><BaseUnit kg="1" m="2" s="-2" rad="-1"/></Unit>
    <Unit name="N.s/m"><BaseUnit kg="1" s="-1"/></Unit>
    <Unit name="N/m"><BaseUnit kg="1" s="-2"/></Unit>
    <Unit name="1/s"><BaseUnit s="-1"/></Unit>
    <Unit name="N.m.s/rad"><BaseUnit kg="1" m="2" s="-1" rad="-1"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="1"><BaseUnit/></Unit>
  </UnitDefinitions>
  <LogCategories>
    <Category name="logStatusWarning" description="warnings: expected events a user should know of (a call that logs one stays OK)"/>
    <Category name="logStatusDiscard" description="calls that return fmi2Discard"/>
    <Category name="logStatusError" description="calls that return fmi2Error: what was wrong and what to do"/>
    <Category name="logStatusFatal" description="calls that return fmi2Fatal (a caught panic); free the instance"/>
    <Category name="logCalls" description="every FMI call with its arguments (verbose)"/>
    <Category name="logSampling" description="sampled-data caution: K_theta*h/I_M of a joint crossed 1 or 2 at this step size (logged once per change, at Warning level; the call stays OK)"/>
    <Category name="logSaturation" description="a torque limit u_max became active or was released"/>
  </LogCategories>
  <DefaultExperiment startTime="0.0" stopTime="5.0" stepSize="0.001"/>
  <ModelVariables>
    <!-- 1 -->
    <ScalarVariable name="theta[1]" valueReference="1" description="link angle q of joint 1 (shoulder)" causality="input" variability="continuous">
      <Real unit="rad" start="0.0"/>
    </ScalarVariable>
    <!-- 2 -->
    <ScalarVariable name="theta[2]" valueReference="2" description="link angle q of joint 2 (elbow, relative to link 1)" causality="input" variability="continuous">
      <Real unit="rad" start="1.5707963267948966"/>
    </ScalarVariable>
    <!-- 3 -->
    <ScalarVariable name="dtheta[1]" valueReference="3" description="link velocity of joint 1 (shoulder)" causality="input" variability="continuous">
      <Real unit="rad/s" start="0.0"/>
    </ScalarVariable>
    <!-- 4 -->
    <ScalarVariable name="dtheta[2]" valueReference="4" description="link velocity of joint 2 (elbow, relative to link 1)" causality="input" variability="continuous">
      <Real unit="rad/s" start="0.0"/>
    </ScalarVariable>
    <!-- 5 -->
    <ScalarVariable name="theta_m[1]" valueReference="5" description="motor angle after the gear of joint 1 (shoulder)" causality="input" variability="continuous">
      <Real unit="rad" start="0.0"/>
    </ScalarVariable>
    <!-- 6 -->
    <ScalarVariable name="theta_m[2]" valueReference="6" description="motor angle after the gear of joint 2 (elbow, relative to link 1)" causality="input" variability="continuous">
      <Real unit="rad" start="1.5707963267948966"/>
    </ScalarVariable>
    <!-- 7 -->
    <ScalarVariable name="dtheta_m[1]" valueReference="7" description="motor velocity after the gear of joint 1 (shoulder)" causality="input" variability="continuous">
      <Real unit="rad/s" start="0.0"/>
    </ScalarVariable>
    <!-- 8 -->
    <ScalarVariable name="dtheta_m[2]" valueReference="8" description="motor velocity after the gear of joint 2 (elbow, relative to link 1)" causality="input" variability="continuous">
      <Real unit="rad/s" start="0.0"/>
    </ScalarVariable>
    <!-- 9 -->
    <ScalarVariable name="F[1]" valueReference="9" description="force on the end effector, workspace x" causality="input" variability="continuous">
      <Real unit="N" start="0.0"/>
    </ScalarVariable>
    <!-- 10 -->
    <ScalarVariable name="F[2]" valueReference="10" description="force on the end effector, workspace y" causality="input" variability="continuous">
      <Real unit="N" start="0.0"/>
    </ScalarVariable>
    <!-- 11 -->
    <ScalarVariable name="dF[1]" valueReference="11" description="rate of the end-effector force, workspace x; 0 when unknown (fmi2SetRealInputDerivatives of F[1] sets it too)" causality="input" variability="continuous">
      <Real unit="N/s" start="0.0"/>
    </ScalarVariable>
    <!-- 12 -->
    <ScalarVariable name="dF[2]" valueReference="12" description="rate of the end-effector force, workspace y; 0 when unknown (fmi2SetRealInputDerivatives of F[2] sets it too)" causality="input" variability="continuous">
      <Real unit="N/s" start="0.0"/>
    </ScalarVariable>
    <!-- 13 -->
    <ScalarVariable name="u[1]" valueReference="13" description="motor torque command of joint 1 (shoulder), within +-u_max[1]" causality="output" variability="continuous">
      <Real unit="N.m"/>
    </ScalarVariable>
    <!-- 14 -->
    <ScalarVariable name="u[2]" valueReference="14" description="motor torque command of joint 2 (elbow, relative to link 1), within +-u_max[2]" causality="output" variability="continuous">
      <Real unit="N.m"/>
    </ScalarVariable>
    <!-- 15 -->
    <ScalarVariable name="p[1]" valueReference="15" description="end-effector position P = f(q), workspace x" causality="output" variability="continuous">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 16 -->
    <ScalarVariable name="p[2]" valueReference="16" description="end-effector position P = f(q), workspace y" causality="output" variability="continuous">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 17 -->
    <ScalarVariable name="p_d[1]" valueReference="17" description="planned end-effector position P_d(t), workspace x" causality="output" variability="continuous">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 18 -->
    <ScalarVariable name="p_d[2]" valueReference="18" description="planned end-effector position P_d(t), workspace y" causality="output" variability="continuous">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 19 -->
    <ScalarVariable name="tau_d[1]" valueReference="19" description="desired spring torque (first law) of joint 1 (shoulder)" causality="output" variability="continuous">
      <Real unit="N.m"/>
    </ScalarVariable>
    <!-- 20 -->
    <ScalarVariable name="tau_d[2]" valueReference="20" description="desired spring torque (first law) of joint 2 (elbow, relative to link 1)" causality="output" variability="continuous">
      <Real unit="N.m"/>
    </ScalarVariable>
    <!-- 21 -->
    <ScalarVariable name="e_tau[1]" valueReference="21" description="spring-torque error K(theta_m - theta) - tau_d of joint 1 (shoulder)" causality="output" variability="continuous">
      <Real unit="N.m"/>
    </ScalarVariable>
    <!-- 22 -->
    <ScalarVariable name="e_tau[2]" valueReference="22" description="spring-torque error K(theta_m - theta) - tau_d of joint 2 (elbow, relative to link 1)" causality="output" variability="continuous">
      <Real unit="N.m"/>
    </ScalarVariable>
    <!-- 23 -->
    <ScalarVariable name="V" valueReference="23" description="value of the Lyapunov function (18); mixed units, compare it with itself only" causality="output" variability="continuous">
      <Real/>
    </ScalarVariable>
    <!-- 24 -->
    <ScalarVariable name="saturated" valueReference="24" description="true while a torque limit u_max is active on either joint" causality="output" variability="discrete">
      <Boolean/>
    </ScalarVariable>
    <!-- 25 -->
    <ScalarVariable name="l[1]" valueReference="25" description="length of link 1" causality="parameter" variability="fixed">
      <Real unit="m" start="0.343"/>
    </ScalarVariable>
    <!-- 26 -->
    <ScalarVariable name="l[2]" valueReference="26" description="length of link 2" causality="parameter" variability="fixed">
      <Real unit="m" start="0.267"/>
    </ScalarVariable>
    <!-- 27 -->
    <ScalarVariable name="m[1]" valueReference="27" description="mass of link 1" causality="parameter" variability="fixed">
      <Real unit="kg" start="0.8"/>
    </ScalarVariable>
    <!-- 28 -->
    <ScalarVariable name="m[2]" valueReference="28" description="mass of link 2" causality="parameter" variability="fixed">
      <Real unit="kg" start="0.3"/>
    </ScalarVariable>
    <!-- 29 -->
    <ScalarVariable name="lc[1]" valueReference="29" description="distance from joint 1 to the centre of mass of link 1" causality="parameter" variability="fixed">
      <Real unit="m" start="0.17"/>
    </ScalarVariable>
    <!-- 30 -->
    <ScalarVariable name="lc[2]" valueReference="30" description="distance from joint 2 to the centre of mass of link 2" causality="parameter" variability="fixed">
      <Real unit="m" start="0.13"/>
    </ScalarVariable>
    <!-- 31 -->
    <ScalarVariable name="I[1]" valueReference="31" description="inertia of link 1 about its centre of mass" causality="parameter" variability="fixed">
      <Real unit="kg.m2" start="0.007843266666666668"/>
    </ScalarVariable>
    <!-- 32 -->
    <ScalarVariable name="I[2]" valueReference="32" description="inertia of link 2 about its centre of mass" causality="parameter" variability="fixed">
      <Real unit="kg.m2" start="0.0017822250000000001"/>
    </ScalarVariable>
    <!-- 33 -->
    <ScalarVariable name="m_elbow" valueReference="33" description="mass lumped at the elbow (joint-2 drive)" causality="parameter" variability="fixed">
      <Real unit="kg" start="1.5"/>
    </ScalarVariable>
    <!-- 34 -->
    <ScalarVariable name="m_tip" valueReference="34" description="mass at the tip (force sensor and tool)" causality="parameter" variability="fixed">
      <Real unit="kg" start="0.25"/>
    </ScalarVariable>
    <!-- 35 -->
    <ScalarVariable name="g" valueReference="35" description="gravity along -y; 0 for an arm in the horizontal plane" causality="parameter" variability="fixed">
      <Real unit="m/s2" start="0.0"/>
    </ScalarVariable>
    <!-- 36 -->
    <ScalarVariable name="K[1]" valueReference="36" description="joint spring stiffness of joint 1 (shoulder)" causality="parameter" variability="fixed">
      <Real unit="N.m/rad" start="9.0"/>
    </ScalarVariable>
    <!-- 37 -->
    <ScalarVariable name="K[2]" valueReference="37" description="joint spring stiffness of joint 2 (elbow, relative to link 1)" causality="parameter" variability="fixed">
      <Real unit="N.m/rad" start="4.0"/>
    </ScalarVariable>
    <!-- 38 -->
    <ScalarVariable name="I_M[1]" valueReference="38" description="motor inertia reflected through the gear, joint 1 (shoulder)" causality="parameter" variability="fixed">
      <Real unit="kg.m2" start="0.0635"/>
    </ScalarVariable>
    <!-- 39 -->
    <ScalarVariable name="I_M[2]" valueReference="39" description="motor inertia reflected through the gear, joint 2 (elbow, relative to link 1)" causality="parameter" variability="fixed">
      <Real unit="kg.m2" start="0.003"/>
    </ScalarVariable>
    <!-- 40 -->
    <ScalarVariable name="D_d[1]" valueReference="40" description="desired workspace damping along x" causality="parameter" variability="tunable">
      <Real unit="N.s/m" start="7.0"/>
    </ScalarVariable>
    <!-- 41 -->
    <ScalarVariable name="D_d[2]" valueReference="41" description="desired workspace damping along y" causality="parameter" variability="tunable">
      <Real unit="N.s/m" start="7.0"/>
    </ScalarVariable>
    <!-- 42 -->
    <ScalarVariable name="K_d[1]" valueReference="42" description="desired workspace stiffness along x" causality="parameter" variability="tunable">
      <Real unit="N/m" start="35.0"/>
    </ScalarVariable>
    <!-- 43 -->
    <ScalarVariable name="K_d[2]" valueReference="43" description="desired workspace stiffness along y" causality="parameter" variability="tunable">
      <Real unit="N/m" start="35.0"/>
    </ScalarVariable>
    <!-- 44 -->
    <ScalarVariable name="K_tau[1]" valueReference="44" description="spring-torque error gain of joint 1 (shoulder) (second law)" causality="parameter" variability="tunable">
      <Real unit="1/s" start="3.8"/>
    </ScalarVariable>
    <!-- 45 -->
    <ScalarVariable name="K_tau[2]" valueReference="45" description="spring-torque error gain of joint 2 (elbow, relative to link 1) (second law)" causality="parameter" variability="tunable">
      <Real unit="1/s" start="3.8"/>
    </ScalarVariable>
    <!-- 46 -->
    <ScalarVariable name="K_theta[1]" valueReference="46" description="motor-velocity error gain of joint 1 (shoulder) (third law); its sampled loop&apos;s margin is stability_radius, and the caution names the largest stable K_theta" causality="parameter" variability="tunable">
      <Real unit="N.m.s/rad" start="4.5"/>
    </ScalarVariable>
    <!-- 47 -->
    <ScalarVariable name="K_theta[2]" valueReference="47" description="motor-velocity error gain of joint 2 (elbow, relative to link 1) (third law); its sampled loop&apos;s margin is stability_radius, and the caution names the largest stable K_theta" causality="parameter" variability="tunable">
      <Real unit="N.m.s/rad" start="2.0"/>
    </ScalarVariable>
    <!-- 48 -->
    <ScalarVariable name="p_o[1]" valueReference="48" description="start of the planned straight line, workspace x" causality="parameter" variability="fixed">
      <Real unit="m" start="0.343"/>
    </ScalarVariable>
    <!-- 49 -->
    <ScalarVariable name="p_o[2]" valueReference="49" description="start of the planned straight line, workspace y" causality="parameter" variability="fixed">
      <Real unit="m" start="0.267"/>
    </ScalarVariable>
    <!-- 50 -->
    <ScalarVariable name="p_f[1]" valueReference="50" description="end of the planned straight line, workspace x" causality="parameter" variability="fixed">
      <Real unit="m" start="0.15"/>
    </ScalarVariable>
    <!-- 51 -->
    <ScalarVariable name="p_f[2]" valueReference="51" description="end of the planned straight line, workspace y" causality="parameter" variability="fixed">
      <Real unit="m" start="0.4"/>
    </ScalarVariable>
    <!-- 52 -->
    <ScalarVariable name="t_f" valueReference="52" description="duration of the cosine blend; the path holds p_f after t_f" causality="parameter" variability="fixed">
      <Real unit="s" start="5.0"/>
    </ScalarVariable>
    <!-- 53 -->
    <ScalarVariable name="u_max[1]" valueReference="53" description="torque limit of joint 1 (shoulder); u is clipped to +-u_max" causality="parameter" variability="tunable">
      <Real unit="N.m" start="8.4"/>
    </ScalarVariable>
    <!-- 54 -->
    <ScalarVariable name="u_max[2]" valueReference="54" description="torque limit of joint 2 (elbow, relative to link 1); u is clipped to +-u_max" causality="parameter" variability="tunable">
      <Real unit="N.m" start="0.82"/>
    </ScalarVariable>
    <!-- 55 -->
    <ScalarVariable name="sampling_ratio[1]" valueReference="55" description="K_theta*h/I_M of joint 1 (shoulder) at the last step size h (before the first step: the default experiment&apos;s), the rotor-only measure of docs/control-law.md (24); the loop&apos;s margin, estimator and delays included, is stability_radius (38)" causality="output" variability="continuous">
      <Real unit="1"/>
    </ScalarVariable>
    <!-- 56 -->
    <ScalarVariable name="sampling_ratio[2]" valueReference="56" description="K_theta*h/I_M of joint 2 (elbow, relative to link 1) at the last step size h (before the first step: the default experiment&apos;s), the rotor-only measure of docs/control-law.md (24); the loop&apos;s margin, estimator and delays included, is stability_radius (38)" causality="output" variability="continuous">
      <Real unit="1"/>
    </ScalarVariable>
    <!-- 57 -->
    <ScalarVariable name="estimate_velocities" valueReference="57" description="estimate the link and motor velocities from the sampled theta and theta_m (an alpha-beta observer, docs/control-law.md (31)) and ignore the dtheta and dtheta_m inputs: for robots that give only angles" causality="parameter" variability="fixed">
      <Boolean start="false"/>
    </ScalarVariable>
    <!-- 58 -->
    <ScalarVariable name="estimate_dF" valueReference="58" description="estimate the force rate from the sampled F (docs/control-law.md (31)) and ignore the dF input" causality="parameter" variability="fixed">
      <Boolean start="false"/>
    </ScalarVariable>
    <!-- 59 -->
    <ScalarVariable name="estimator_cutoff_link" valueReference="59" description="bandwidth f_o of the estimator on the link angles theta (double pole at 2 pi f_o): its rates lag a steadily accelerating signal by about 2/(2 pi f_o) - h/2 (docs/control-law.md (32)); 10.14 ms at the default and h = 1 ms" causality="parameter" variability="fixed">
      <Real unit="Hz" min="0.001" start="30.0"/>
    </ScalarVariable>
    <!-- 60 -->
    <ScalarVariable name="estimator_cutoff_motor" valueReference="60" description="bandwidth f_o of the estimator on the motor angles theta_m; keep 2 pi f_o above K_theta/I_M of joint 2 (double pole at 2 pi f_o): its rates lag a steadily accelerating signal by about 2/(2 pi f_o) - h/2 (docs/control-law.md (32)); 1.78 ms at the default and h = 1 ms" causality="parameter" variability="fixed">
      <Real unit="Hz" min="0.001" start="150.0"/>
    </ScalarVariable>
    <!-- 61 -->
    <ScalarVariable name="estimator_cutoff_dF" valueReference="61" description="bandwidth f_o of the estimator on the force F (double pole at 2 pi f_o): its rates lag a steadily accelerating signal by about 2/(2 pi f_o) - h/2 (docs/control-law.md (32)); 10.14 ms at the default and h = 1 ms" causality="parameter" variability="fixed">
      <Real unit="Hz" min="0.001" start="30.0"/>
    </ScalarVariable>
    <!-- 62 -->
    <ScalarVariable name="gain_time_constant" valueReference="62" description="time constant T_g of the first-order filter through which a change of the tunable gains D_d, K_d, K_tau, K_theta reaches the law (docs/control-law.md (33)): the first period after a step carries about h/T_g of it; 0: at once, a bump" causality="parameter" variability="fixed">
      <Real unit="s" min="0.0" start="0.1"/>
    </ScalarVariable>
    <!-- 63 -->
    <ScalarVariable name="stability_radius[1]" valueReference="63" description="spectral radius of the sampled motor loop of joint 1 (shoulder) as configured: gains, step h (the last step&apos;s; before the first, the default experiment&apos;s), estimator, delays (docs/control-law.md (38)); &lt;= 0.95 stable, below 1 poorly damped, 1 or more unstable (39); the largest finite number where it cannot be computed" causality="output" variability="continuous">
      <Real unit="1"/>
    </ScalarVariable>
    <!-- 64 -->
    <ScalarVariable name="stability_radius[2]" valueReference="64" description="spectral radius of the sampled motor loop of joint 2 (elbow, relative to link 1) as configured: gains, step h (the last step&apos;s; before the first, the default experiment&apos;s), estimator, delays (docs/control-law.md (38)); &lt;= 0.95 stable, below 1 poorly damped, 1 or more unstable (39); the largest finite number where it cannot be computed" causality="output" variability="continuous">
      <Real unit="1"/>
    </ScalarVariable>
    <!-- 65 -->
    <ScalarVariable name="coupling_delay_steps" valueReference="65" description="how the master feeds u to the plant: 0 in the same step (Gauss-Seidel, the declared feedthrough honoured), 1 one step later (Jacobi: libcosim, fmpy&apos;s simulate_ssp, OMSimulator&apos;s default); FMI gives the FMU no way to know, so the default is the safe 1 (docs/coupling.md)" causality="parameter" variability="fixed">
      <Integer min="0" max="1" start="1"/>
    </ScalarVariable>
    <!-- 66 -->
    <ScalarVariable name="sensor_delay_steps" valueReference="66" description="periods by which the measurements arrive late (1 for the plant&apos;s sensor_delay = true), for stability_radius" causality="parameter" variability="fixed">
      <Integer min="0" max="16" start="0"/>
    </ScalarVariable>
    <!-- 67 -->
    <ScalarVariable name="loop_delay_steps" valueReference="67" description="further delay of the loop in periods (an HIL session&apos;s agreed command delay), for stability_radius" causality="parameter" variability="fixed">
      <Integer min="0" max="16" start="0"/>
    </ScalarVariable>
    <!-- 68 -->
    <ScalarVariable name="strict_stability" valueReference="68" description="refuse (Error) to leave initialization, and any later step, while a joint&apos;s stability_radius is 1 or more; the log line says which gain or cutoff to change" causality="parameter" variability="fixed">
      <Boolean start="false"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="13" dependencies="1 2 3 4 5 6 7 8 9 10 11 12"/>
      <Unknown index="14" dependencies="1 2 3 4 5 6 7 8 9 10 11 12"/>
      <Unknown index="15" dependencies="1 2"/>
      <Unknown index="16" dependencies="1 2"/>
      <Unknown index="17" dependencies=""/>
      <Unknown index="18" dependencies=""/>
      <Unknown index="19" dependencies="1 2 3 4"/>
      <Unknown index="20" dependencies="1 2 3 4"/>
      <Unknown index="21" dependencies="1 2 3 4 5 6"/>
      <Unknown index="22" dependencies="1 2 3 4 5 6"/>
      <Unknown index="23" dependencies="1 2 3 4 5 6 7 8 9 10"/>
      <Unknown index="24" dependencies="1 2 3 4 5 6 7 8 9 10 11 12"/>
      <Unknown index="55" dependencies=""/>
      <Unknown index="56" dependencies=""/>
      <Unknown index="63" dependencies=""/>
      <Unknown index="64" dependencies=""/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="13" dependencies="1 2 3 4 5 6 7 8 9 10 11 12 25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
      <Unknown index="14" dependencies="1 2 3 4 5 6 7 8 9 10 11 12 25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
      <Unknown index="15" dependencies="1 2 25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
      <Unknown index="16" dependencies="1 2 25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
      <Unknown index="17" dependencies="25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
      <Unknown index="18" dependencies="25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
      <Unknown index="19" dependencies="1 2 3 4 25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
      <Unknown index="20" dependencies="1 2 3 4 25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
      <Unknown index="21" dependencies="1 2 3 4 5 6 25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
      <Unknown index="22" dependencies="1 2 3 4 5 6 25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
      <Unknown index="23" dependencies="1 2 3 4 5 6 7 8 9 10 25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
      <Unknown index="24" dependencies="1 2 3 4 5 6 7 8 9 10 11 12 25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
      <Unknown index="55" dependencies="25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
      <Unknown index="56" dependencies="25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
      <Unknown index="63" dependencies="25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
      <Unknown index="64" dependencies="25 26 27 28 29 30 31 32 33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 57 58 59 60 61 62 65 66 67 68"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
