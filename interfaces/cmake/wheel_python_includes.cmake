# The PyPI ROS wheels export their *__rosidl_generator_py targets with the
# include directories of the image they were built in
# (/opt/python/cp311-cp311/include/python3.11 and its numpy), which do not
# exist on the machine building here: CMake's generate step refuses a target
# naming a missing include directory. Point every such imported target at
# this Python's headers and numpy's. On a ROS install the paths exist and
# nothing is changed.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)

function(illm_fix_wheel_python_includes)
  get_directory_property(imported IMPORTED_TARGETS)
  foreach(target IN LISTS imported)
    if(target MATCHES "__rosidl_generator_py$")
      get_target_property(dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
      set(missing FALSE)
      foreach(dir IN LISTS dirs)
        if(dir AND NOT EXISTS "${dir}")
          set(missing TRUE)
        endif()
      endforeach()
      if(missing)
        set_target_properties(${target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES
          "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
      endif()
    endif()
  endforeach()
endfunction()
