<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile for camera images larger than ~0.5 MB (objdepth_ros, docs/node.md "Real image sizes").

  Fast DDS's default shared-memory segment is 512 KB. A larger sample (a raw 1242x375 rgb8 image is 1.4 MB,
  1920x1080 is 6.2 MB) goes over UDP in fragments instead, and with the best-effort QoS of camera topics one
  lost fragment loses the frame: measured on one host, half of the 10 Hz raw 1242x375 frames never reached the
  node. With this profile (a 32 MB segment, and 4 MB socket buffers for the UDP path) every frame arrived.

  Use it in every process of the pipeline: the camera driver (or `objdepth play`) and the node:
      export FASTRTPS_DEFAULT_PROFILES_FILE=$(objdepth share config/fastdds_large_images.xml)
  (Jazzy reads FASTRTPS_DEFAULT_PROFILES_FILE; newer Fast DDS also FASTDDS_DEFAULT_PROFILES_FILE.)
  The UDP buffer sizes are capped by the kernel's net.core.rmem_max / wmem_max.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large_images</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp_large_buffers</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="objdepth_large_images" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_large_images</transport_id>
        <transport_id>udp_large_buffers</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
