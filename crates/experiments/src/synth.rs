//! `synth` experiment (not built yet).
