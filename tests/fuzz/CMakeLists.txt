# libFuzzer targets, one per input the program reads (README, "Hardening"). Each has a corpus of
# valid seeds and kept regression inputs in tests/corpus/<target>/; CTest runs each for a few
# seconds (SPREADLAB_FUZZ_SECONDS) over that corpus, bench/fuzz.sh for minutes.
set(SPREADLAB_FUZZ_SECONDS 8 CACHE STRING "Seconds each fuzz target runs under CTest")

function(spreadlab_fuzz name source reader)
  add_executable(${name} ${source} ${SPREADLAB_SANITIZER_OPTIONS})
  target_link_libraries(${name} PRIVATE spreadlab_pipeline)
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_definitions(${name} PRIVATE FUZZ_READER_${reader}
                                                  SPREADLAB_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  set(corpus ${PROJECT_SOURCE_DIR}/tests/corpus/${name})
  set(work ${CMAKE_CURRENT_BINARY_DIR}/runs/${name})
  # New inputs go to the build folder's working corpus; the kept corpus is only read. Any
  # crash, leak, sanitizer report, hang (-timeout) or single allocation above 1 GiB fails.
  add_test(NAME fuzz:${name}
           COMMAND ${CMAKE_COMMAND} -E env ASAN_OPTIONS=detect_leaks=1
                   ${CMAKE_CURRENT_SOURCE_DIR}/run_fuzz.sh $<TARGET_FILE:${name}> ${work} ${corpus}
                   -max_total_time=${SPREADLAB_FUZZ_SECONDS} -timeout=10 -rss_limit_mb=3072
                   -malloc_limit_mb=1024 -print_final_stats=1)
endfunction()

spreadlab_fuzz(fuzz_scene_toml fuzz_toml.cpp SCENE)
spreadlab_fuzz(fuzz_beam_toml fuzz_toml.cpp BEAM)
spreadlab_fuzz(fuzz_calibrate_toml fuzz_toml.cpp CALIBRATE)
spreadlab_fuzz(fuzz_foils_toml fuzz_toml.cpp FOILS)
spreadlab_fuzz(fuzz_pipeline_toml fuzz_toml.cpp PIPELINE)
spreadlab_fuzz(fuzz_depth_map_h5 fuzz_hdf5.cpp DEPTH_MAP)
spreadlab_fuzz(fuzz_frames_h5 fuzz_hdf5.cpp FRAMES)
spreadlab_fuzz(fuzz_restart_h5 fuzz_hdf5.cpp RESTART)
spreadlab_fuzz(fuzz_transmission_h5 fuzz_hdf5.cpp TRANSMISSION)
spreadlab_fuzz(fuzz_tiff fuzz_tiff.cpp TIFF)
spreadlab_fuzz(fuzz_db_sql fuzz_db_sql.cpp SQL)
