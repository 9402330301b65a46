<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile of the stack's processes (run_experiment points
  FASTRTPS_DEFAULT_PROFILES_FILE here unless it is set; so does the launch file).

  Why: a participant announces itself 5 times 100 ms apart, then every 3 s. A process that
  comes up after the others' first burst (its imports took longer on a busy CPU) matched them
  only at the next periodic announcement: in warm runs at rest the scenario waited 3.5-3.9 s
  for the plant's and the controller's services in 5 of 18 runs without this profile (3 of the
  6 interleaved with the runs below), 0.1-0.5 s in the others. With 40 announcements 100 ms
  apart (4 s) it waited 0.19-0.96 s in all 6 runs.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="inverter_stack" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>40</count>
              <period><nanosec>100000000</nanosec></period>
            </initialAnnouncements>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
