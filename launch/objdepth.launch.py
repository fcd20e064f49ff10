"""Launch the objdepth node: `ros2 launch objdepth_ros objdepth.launch.py checkpoint:=MODEL.pt`.

Arguments (`ros2 launch objdepth_ros objdepth.launch.py --show-args` lists them):

  params_file      node parameters YAML (default: the installed config/objdepth_node.yaml)
  checkpoint       model checkpoint; overrides the params file's `checkpoint` when given
  namespace        ROS namespace of the node (its outputs are then /NAMESPACE/objdepth/...)
  image            topic the node's relative input `image` is remapped to (default /camera/image_raw)
  camera_info      topic the node's relative input `camera_info` is remapped to (default /camera/camera_info)
  image_transport  raw | compressed (the node parameter; compressed subscribes to <image>/compressed)
"""

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

PACKAGE = "objdepth_ros"
EXECUTABLE = "objdepth_node"
NODE_NAME = "objdepth"
# launch argument -> node parameter it sets when not empty
PARAMETER_ARGUMENTS = {"checkpoint": "checkpoint", "image_transport": "image_transport"}
# launch argument -> the node's relative input name it remaps
REMAP_ARGUMENTS = {"image": "image", "camera_info": "camera_info"}


def _node(context):
    values = {name: LaunchConfiguration(name).perform(context) for name in
              ("params_file", "namespace", *PARAMETER_ARGUMENTS, *REMAP_ARGUMENTS)}
    overrides = {param: values[arg] for arg, param in PARAMETER_ARGUMENTS.items() if values[arg]}
    return [Node(
        package=PACKAGE,
        executable=EXECUTABLE,
        name=NODE_NAME,
        namespace=values["namespace"],
        parameters=[values["params_file"], overrides] if overrides else [values["params_file"]],
        remappings=[(node_name, values[arg]) for arg, node_name in REMAP_ARGUMENTS.items()],
        output="screen",
        emulate_tty=True,
    )]


def generate_launch_description():
    default_params = [FindPackageShare(PACKAGE), "/config/objdepth_node.yaml"]
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="node parameters YAML (config/objdepth_node.yaml)"),
        DeclareLaunchArgument("checkpoint", default_value="",
                              description="model checkpoint; empty = the params file's checkpoint"),
        DeclareLaunchArgument("namespace", default_value="", description="ROS namespace of the node"),
        DeclareLaunchArgument("image", default_value="/camera/image_raw",
                              description="camera image topic (remaps the node's input 'image')"),
        DeclareLaunchArgument("camera_info", default_value="/camera/camera_info",
                              description="CameraInfo topic (remaps the node's input 'camera_info')"),
        DeclareLaunchArgument("image_transport", default_value="",
                              description="raw | compressed; empty = the params file's image_transport"),
        OpaqueFunction(function=_node),
    ])
