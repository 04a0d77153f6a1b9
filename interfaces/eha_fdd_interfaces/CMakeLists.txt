cmake_minimum_required(VERSION 3.8)
project(eha_fdd_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME} "msg/JamStatus.msg" DEPENDENCIES builtin_interfaces std_msgs)

# The ROS 2 wheels (a venv, tools/bootstrap.py) export their Python targets with the include paths of
# the machine that built them (/opt/python/cp3XX-cp3XX/...), which CMake refuses at generation; point
# those at this interpreter's. A ROS install has no such paths: nothing changes there.
get_property(_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  get_target_property(_include ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(_include AND "${_include}" MATCHES "^/opt/python/|;/opt/python/")
    list(FILTER _include EXCLUDE REGEX "^/opt/python/")
    list(APPEND _include ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
    set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_include}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
