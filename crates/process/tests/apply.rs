//! Runs in its own process (an integration test binary with one test), so writing the
//! environment here races with nothing.

#[test]
fn defaults_respect_the_users_choice_and_report_what_is_in_force() {
    std::env::set_var("CANDLE_NUM_THREADS", "3");
    // SAFETY: this test binary has this single test; the harness thread is the only one
    // touching the environment.
    let applied = unsafe { radarloc_process::apply_defaults() };
    assert_eq!(
        applied.candle_threads, "3",
        "a user's CANDLE_NUM_THREADS is kept"
    );
    std::env::remove_var("CANDLE_NUM_THREADS");
    let applied = unsafe { radarloc_process::apply_defaults() };
    assert_eq!(applied.candle_threads, "1");
    if cfg!(all(target_os = "linux", target_env = "gnu")) {
        let expected = if radarloc_process::environment_tunes_malloc() {
            "malloc as tuned by the environment"
        } else {
            "malloc keeps freed memory (mmap threshold 32 MiB, trim threshold 1 GiB)"
        };
        assert_eq!(applied.malloc, expected);
    }
}
