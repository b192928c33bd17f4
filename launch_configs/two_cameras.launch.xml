<!-- The same suite as two_cameras.yaml for users with ROS 2 installed
     (`ros2 launch two_cameras.launch.xml`), with the stitch4d executables on PATH.
     Not tried here: these machines have no ROS 2 install. DDS binds to loopback like the
     YAML config; change the interface arguments to reach other hosts. -->
<launch>
  <executable cmd="stitch4d-ingest --name cam0 --index 0 --image-topic /cam0/image_raw --pose-topic /cam0/pose --interface 127.0.0.1" name="ingest_cam0" output="screen"/>
  <executable cmd="stitch4d-ingest --name cam1 --index 1 --image-topic /cam1/image_raw --pose-topic /cam1/pose --interface 127.0.0.1" name="ingest_cam1" output="screen"/>
  <executable cmd="stitch4d-bridge --cameras cam0,cam1 --profile ci --camera-height 2.5 --lower-bound-ms 90 --interface 127.0.0.1" name="bridge" output="screen"/>
  <executable cmd="stitch4d-recon --cameras 2 --profile ci --interface 127.0.0.1" name="recon" output="screen"/>
</launch>
