<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile for multi-megabyte images between processes on one host.
     The built-in shared-memory segment (0.5 MB) drops most 2-9 MB frames; a 64 MB
     segment carries 1936x1216 rgb8 at 30 Hz. UDPv4 stays for other hosts. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
      <maxMessageSize>67108864</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp</transport_id>
      <type>UDPv4</type>
      <!-- A best-effort image is lost with any of its ~110 datagrams: the socket must hold a
           whole 7 MB frame. The kernel caps these at net.core.{w,r}mem_max (then doubles). -->
      <sendBufferSize>16777216</sendBufferSize>
      <receiveBufferSize>16777216</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="bifocal_large_data" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_large</transport_id>
        <transport_id>udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
