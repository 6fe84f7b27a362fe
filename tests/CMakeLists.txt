# One Catch2 executable per module; end-to-end CLI tests drive the spreadlab binary.
function(spreadlab_test name)
  add_executable(${name} ${ARGN} ${SPREADLAB_SANITIZER_OPTIONS})
  target_link_libraries(${name} PRIVATE spreadlab_pipeline Catch2::Catch2WithMain)
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_definitions(${name} PRIVATE
    SPREADLAB_EXE="$<TARGET_FILE:spreadlab>"
    SPREADLAB_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  add_dependencies(${name} spreadlab)
  # ctest -j runs test processes side by side on few cores: OpenMP threads that spin while
  # waiting would then starve each other, so they sleep instead.
  # -w NoTests: a test name ctest cannot pass through whole (a ";" splits it) matches nothing,
  # and that fails instead of passing with no test run.
  # A sanitizer build runs the fast set: every test but those tagged [slow] (the release build
  # runs those).
  set(spec "")
  if(SPREADLAB_SANITIZE)
    set(spec TEST_SPEC "~[slow]")
  endif()
  catch_discover_tests(${name} ${spec} TEST_PREFIX "${name}:" EXTRA_ARGS -w NoTests
                       PROPERTIES ENVIRONMENT "OMP_WAIT_POLICY=PASSIVE")
endfunction()

spreadlab_test(test_layer layer/test_depth_map.cpp layer/test_stats.cpp layer/test_trend.cpp)
spreadlab_test(test_db db/test_database.cpp)
spreadlab_test(test_xray xray/test_model.cpp xray/test_inversion.cpp xray/test_synthetic.cpp)
spreadlab_test(test_dem dem/test_contact.cpp dem/test_engine.cpp dem/test_projection.cpp
               dem/test_tool.cpp dem/test_spread.cpp dem/test_pins.cpp)
target_link_libraries(test_dem PRIVATE spreadlab_dem)
spreadlab_test(test_pipeline pipeline/test_config.cpp pipeline/test_cli.cpp pipeline/test_stats_db.cpp
               pipeline/test_simulate.cpp pipeline/test_sweep.cpp pipeline/test_calibrate.cpp
               pipeline/test_calibrate_beam.cpp pipeline/test_export.cpp pipeline/test_pipeline.cpp
               pipeline/test_transmission.cpp pipeline/test_bad_input.cpp pipeline/test_pins.cpp
               pipeline/test_dem_simulator.cpp)

add_test(NAME xray_independent_curve
         COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/xray/independent_curve.py
                 $<TARGET_FILE:spreadlab>)
spreadlab_test(test_architecture test_architecture.cpp)
spreadlab_test(test_calibration calibration/test_calibration.cpp calibration/test_beam_fit.cpp
               calibration/test_joint.cpp)

# Faults injected (README, "Hardening"): the quick runs of the benchmark scripts, which fail on
# any broken invariant. The kills run DEM sweeps and calibrations: release build only.
if(SPREADLAB_SANITIZE)
  set(faults_light 1)  # DEM under a sanitizer is slow: the light set (see the script)
else()
  set(faults_light 0)
endif()
add_test(NAME faults_disk_full_read_only_concurrent
         COMMAND ${CMAKE_COMMAND} -E env BUILD_DIR=${CMAKE_BINARY_DIR} FAULTS_LIGHT=${faults_light}
                 ${PROJECT_SOURCE_DIR}/bench/bench_faults.sh --quick)
if(NOT SPREADLAB_SANITIZE)
  add_test(NAME faults_kill_9_and_mpi_rank
           COMMAND ${CMAKE_COMMAND} -E env BUILD_DIR=${CMAKE_BINARY_DIR}
                   ${PROJECT_SOURCE_DIR}/bench/bench_kill.sh --quick)
endif()
set_tests_properties(faults_disk_full_read_only_concurrent PROPERTIES ENVIRONMENT
                     "OMP_WAIT_POLICY=PASSIVE")
