<?xml version="1.0" encoding="UTF-8"?>
<!--
  Loopback only (docs/pipeline.md, "Localhost by default"). The runner
  (ff_bringup.pipeline), tools/with_env and cell.launch.py give this file to
  their processes as FASTRTPS_DEFAULT_PROFILES_FILE when
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, without ROS_STATIC_PEERS, and no
  profile of the user's own is set.

  With that range rmw_fastrtps (Jazzy) appends a shared-memory transport and a
  UDPv4 transport on every interface to the default participant's transports.
  This file puts a UDPv4 transport bound to 127.0.0.1 ahead of them: it opens
  every listening port first, on loopback, so the appended UDPv4 transport is
  left with its send sockets only. maxInitialPeersRange is rmw's 32, so the
  discovery still reaches 32 processes on the host. There is no shared-memory
  transport here on purpose: rmw's carries the samples between processes, as
  before; a second one would open a second segment in every process.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>ff_udp_loopback</transport_id>
      <type>UDPv4</type>
      <maxInitialPeersRange>32</maxInitialPeersRange>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="ff_localhost" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>ff_udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
