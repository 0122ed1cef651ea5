<?xml version="1.0"?>
<!-- FDI dialect of the zagi-fdi onboard fault monitor (RAKF, Hajiyev 2026).
     Includes ardupilotmega.xml (and so common.xml) so one parser decodes everything the
     service meets, AOA_SSA included. Message id 52100 lies in the unallocated block
     52100-59999. A ground station that wants FDI_STATUS generates its parser from this file
     next to pymavlink's message_definitions (or dialects/v20) folder. -->
<mavlink>
  <include>ardupilotmega.xml</include>
  <version>3</version>
  <dialect>152</dialect>
  <enums>
    <enum name="FDI_STATE">
      <description>Supervisor state (paper Fig. B-1).</description>
      <entry value="0" name="FDI_STATE_NOMINAL">
        <description>Optimal Kalman filter running, detector armed.</description>
      </entry>
      <entry value="1" name="FDI_STATE_ISOLATING">
        <description>Fault detected; R- and Q-adaptive filters run side by side for m steps.</description>
      </entry>
      <entry value="2" name="FDI_STATE_SENSOR_FAULT">
        <description>Isolated as a sensor fault; estimates from the R-adaptive filter (RKF).</description>
      </entry>
      <entry value="3" name="FDI_STATE_ACTUATOR_FAULT">
        <description>Isolated as an actuator fault; estimates from the Q-adaptive filter (AKF).</description>
      </entry>
      <entry value="4" name="FDI_STATE_NO_DATA">
        <description>No data from the autopilot for [link] silence_alert_s: nothing is being monitored; the other fields hold the last state.</description>
      </entry>
    </enum>
    <enum name="FDI_FAULT_CLASS">
      <description>Class of the isolated fault.</description>
      <entry value="0" name="FDI_FAULT_CLASS_NONE">
        <description>No fault isolated.</description>
      </entry>
      <entry value="1" name="FDI_FAULT_CLASS_SENSOR">
        <description>Sensor fault.</description>
      </entry>
      <entry value="2" name="FDI_FAULT_CLASS_ACTUATOR">
        <description>Actuator fault.</description>
      </entry>
    </enum>
    <enum name="FDI_FILTER">
      <description>Filter whose estimate the monitor reports.</description>
      <entry value="0" name="FDI_FILTER_OKF">
        <description>Optimal (non-adaptive) Kalman filter.</description>
      </entry>
      <entry value="1" name="FDI_FILTER_RKF">
        <description>R-adaptive (measurement noise scaling) filter.</description>
      </entry>
      <entry value="2" name="FDI_FILTER_AKF">
        <description>Q-adaptive (process noise fading) filter.</description>
      </entry>
    </enum>
    <enum name="FDI_CHANNEL">
      <description>Faulty channel: the 9 measured states of the ZAGI model, then the 4 inputs. The name field of FDI_STATUS carries the channel name for other airframes.</description>
      <entry value="0" name="FDI_CHANNEL_NONE"><description>No channel.</description></entry>
      <entry value="1" name="FDI_CHANNEL_U"><description>Forward velocity u.</description></entry>
      <entry value="2" name="FDI_CHANNEL_W"><description>Vertical velocity w.</description></entry>
      <entry value="3" name="FDI_CHANNEL_Q"><description>Pitch rate q.</description></entry>
      <entry value="4" name="FDI_CHANNEL_THETA"><description>Pitch attitude theta.</description></entry>
      <entry value="5" name="FDI_CHANNEL_H"><description>Altitude h.</description></entry>
      <entry value="6" name="FDI_CHANNEL_BETA"><description>Sideslip beta.</description></entry>
      <entry value="7" name="FDI_CHANNEL_P"><description>Roll rate p.</description></entry>
      <entry value="8" name="FDI_CHANNEL_R"><description>Yaw rate r.</description></entry>
      <entry value="9" name="FDI_CHANNEL_PHI"><description>Roll attitude phi.</description></entry>
      <entry value="10" name="FDI_CHANNEL_ELEVATOR"><description>Elevator (elevon pitch).</description></entry>
      <entry value="11" name="FDI_CHANNEL_THROTTLE"><description>Throttle.</description></entry>
      <entry value="12" name="FDI_CHANNEL_AILERON"><description>Aileron (elevon roll).</description></entry>
      <entry value="13" name="FDI_CHANNEL_RUDDER"><description>Rudder.</description></entry>
      <entry value="255" name="FDI_CHANNEL_OTHER"><description>A channel not in this list; see channel_name.</description></entry>
    </enum>
  </enums>
  <messages>
    <message id="52100" name="FDI_STATUS">
      <description>State of the onboard sensor/actuator fault monitor (Robust Adaptive Kalman Filter), sent at a configurable rate by the companion computer.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Time since the monitor started.</field>
      <field type="uint32_t" name="step">Supervisor step counter (model steps of dt).</field>
      <field type="uint8_t" name="state" enum="FDI_STATE">Supervisor state.</field>
      <field type="uint8_t" name="active_filter" enum="FDI_FILTER">Filter whose estimate is in use.</field>
      <field type="uint8_t" name="fault_class" enum="FDI_FAULT_CLASS">Class of the isolated fault.</field>
      <field type="uint8_t" name="channel" enum="FDI_CHANNEL">Faulty channel.</field>
      <field type="char[16]" name="channel_name">Faulty channel name, empty if none.</field>
      <field type="float" name="nqi">Normalised innovation squared (paper eq. 18) this step.</field>
      <field type="float" name="nqi_threshold">Chi-square threshold of the per-step test (eq. 19).</field>
      <field type="float" name="test_statistic">Statistic of the configured detector (equals nqi in paper mode).</field>
      <field type="float" name="test_threshold">Threshold of the configured detector.</field>
      <field type="float" name="eps_rkf">Performance criterion of the RKF (eq. 22); NaN when not evaluated.</field>
      <field type="float" name="eps_akf">Performance criterion of the AKF (eq. 22); NaN when not evaluated.</field>
      <field type="float" name="confidence">Isolation confidence 0..1; NaN when unknown.</field>
      <field type="float[9]" name="scale_factors">Measurement noise scale factors S* (eq. 10), one per sensor channel; 1 while the RKF is idle.</field>
      <field type="float[9]" name="fading_factors">Process noise fading factors Psi* (eq. 16), one per state; 1 while the AKF is idle.</field>
      <field type="uint16_t" name="missing_mask">Bit i set: sensor channel i (FDI_CHANNEL value i+1) missing this step.</field>
      <field type="uint8_t" name="rejected">1 if the last step was rejected (non-finite input), else 0.</field>
    </message>
  </messages>
</mavlink>
