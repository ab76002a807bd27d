//! `embed_radar` (`cargo xtask embed-radar`): descriptors of the published RadarLoc's
//! PyTorch fixtures, from a tensor or an image folder, against PyTorch's own outputs; bad
//! inputs named; runs with and without canonical phase.

use std::path::{Path, PathBuf};

use radarloc_experiments::embed::*;
use radarloc_polar::read_downsampled;
use radarloc_radar_net::candle_core::{DType, Device, Tensor};

use anyhow::Context;

/// The fixtures these tests and the crate's own read: their absence fails here, visibly.
#[test]
fn fixtures_present() {
    radarloc_fixtures::assert_present(&["torch/radarloc_random.safetensors", "real/robotcar"]);
}

fn fixtures() -> Option<PathBuf> {
    radarloc_fixtures::require("torch/radarloc_random.safetensors")?;
    radarloc_fixtures::root()
}

fn options(fx: &Path, input: EmbedInput, out: PathBuf) -> EmbedOptions {
    EmbedOptions {
        weights: fx.join("torch/radarloc_random.safetensors"),
        input,
        out,
        batch_size: 3,
        network: RadarLocConfig::default(),
        normalize: NormalizeConfig::default(),
        preprocess: EmbedPreprocess::default(),
    }
}

fn desc_eval(fx: &Path) -> anyhow::Result<Tensor> {
    let out = radarloc_radar_net::candle_core::safetensors::load(
        fx.join("torch/outputs.safetensors"),
        &Device::Cpu,
    )?;
    out.get("desc_eval").cloned().context("desc_eval")
}

fn rel_to_max(a: &Tensor, b: &Tensor) -> anyhow::Result<f64> {
    let d = (a - b)?.abs()?.max_all()?.to_scalar::<f32>()? as f64;
    let m = b.abs()?.max_all()?.to_scalar::<f32>()? as f64;
    Ok(d / m)
}

#[test]
fn tensor_input_reproduces_pytorch_descriptors() -> anyhow::Result<()> {
    let Some(fx) = fixtures() else { return Ok(()) };
    let tmp = tempfile::tempdir()?;
    for out in [
        tmp.path().join("d.npy"),
        tmp.path().join("sub/d.safetensors"),
    ] {
        let opts = options(
            &fx,
            EmbedInput::Tensor(fx.join("torch/inputs.safetensors")),
            out.clone(),
        );
        let s = embed_radar(&opts)?;
        assert_eq!((s.count, s.dim), (4, 256));
        let got = if out.extension().is_some_and(|e| e == "npy") {
            Tensor::read_npy(&out)?
        } else {
            radarloc_radar_net::candle_core::safetensors::load(&out, &Device::Cpu)?
                .remove("descriptors")
                .context("descriptors")?
        };
        let r = rel_to_max(&got, &desc_eval(&fx)?)?;
        eprintln!(
            "{}: rel_to_max vs PyTorch desc_eval = {r:.2e}",
            out.display()
        );
        assert!(r <= 1e-5, "{r}");
    }
    Ok(())
}

#[test]
fn image_folder_reproduces_pytorch_descriptors() -> anyhow::Result<()> {
    let Some(fx) = fixtures() else { return Ok(()) };
    let tmp = tempfile::tempdir()?;
    let scans = tmp.path().join("polar_384_128");
    std::fs::create_dir(&scans)?;
    // names sort as fixture x[0] (MulRan) then x[1] (RobotCar)
    std::fs::copy(
        fx.join("opencv/mulran_1567410201812840928_384x128.png"),
        scans.join("a.png"),
    )?;
    std::fs::copy(
        fx.join("opencv/robotcar_1547131046353776_384x128.png"),
        scans.join("b.png"),
    )?;
    std::fs::write(scans.join("notes.txt"), "not a scan")?;
    let out = tmp.path().join("desc.npy");
    let mut opts = options(&fx, EmbedInput::Images(scans), out.clone());
    opts.batch_size = 1;
    let s = embed_radar(&opts)?;
    assert_eq!((s.count, s.dim), (2, 256));
    assert_eq!(
        std::fs::read_to_string(s.names.context("names")?)?,
        "a.png\nb.png\n"
    );
    let got = Tensor::read_npy(&out)?;
    let want = desc_eval(&fx)?.narrow(0, 0, 2)?;
    let r = rel_to_max(&got, &want)?;
    eprintln!("images: rel_to_max vs PyTorch desc_eval[0..2] = {r:.2e}");
    assert!(r <= 1e-5, "{r}");
    Ok(())
}

#[test]
fn bad_inputs_give_errors_naming_the_file() -> anyhow::Result<()> {
    let Some(fx) = fixtures() else { return Ok(()) };
    let tmp = tempfile::tempdir()?;
    let t = tmp.path();
    let msg = |opts: &EmbedOptions| {
        embed_radar(opts)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default()
    };

    let wrong_ext = options(
        &fx,
        EmbedInput::Tensor(fx.join("torch/inputs.safetensors")),
        t.join("d.csv"),
    );
    assert!(
        msg(&wrong_ext).contains(".npy or .safetensors"),
        "{}",
        msg(&wrong_ext)
    );

    std::fs::create_dir(t.join("empty"))?;
    let empty = options(&fx, EmbedInput::Images(t.join("empty")), t.join("d.npy"));
    assert!(msg(&empty).contains("no .png scans"), "{}", msg(&empty));

    std::fs::create_dir(t.join("small"))?;
    std::fs::copy(
        fx.join("opencv/mulran_1567410201812840928_120x40.png"),
        t.join("small/x.png"),
    )?;
    let small = options(&fx, EmbedInput::Images(t.join("small")), t.join("d.npy"));
    assert!(msg(&small).contains("x.png"), "{}", msg(&small));

    let shape = Tensor::zeros((2, 1, 64, 384), DType::F32, &Device::Cpu)?;
    shape.save_safetensors("x", t.join("shape.safetensors"))?;
    let bad_shape = options(
        &fx,
        EmbedInput::Tensor(t.join("shape.safetensors")),
        t.join("d.npy"),
    );
    assert!(
        msg(&bad_shape).contains("[2, 1, 64, 384]"),
        "{}",
        msg(&bad_shape)
    );

    let mut v = vec![0f32; INPUT_HEIGHT * INPUT_WIDTH];
    v[5 * INPUT_WIDTH + 7] = f32::NAN;
    Tensor::from_vec(v, (1, 1, INPUT_HEIGHT, INPUT_WIDTH), &Device::Cpu)?
        .save_safetensors("img", t.join("nan.safetensors"))?;
    let nan = options(
        &fx,
        EmbedInput::Tensor(t.join("nan.safetensors")),
        t.join("d.npy"),
    );
    assert!(msg(&nan).contains("row 5, column 7"), "{}", msg(&nan));

    let mut no_weights = options(
        &fx,
        EmbedInput::Tensor(fx.join("torch/inputs.safetensors")),
        t.join("d.npy"),
    );
    no_weights.weights = t.join("missing.pth");
    assert!(
        msg(&no_weights).contains("missing.pth"),
        "{}",
        msg(&no_weights)
    );
    assert!(!t.join("d.npy").exists());
    Ok(())
}

/// A run folder holding the fixture weights and a config with the given input.
fn fake_run(dir: &Path, fx: &Path, input: &str, network: &str) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    std::fs::copy(
        fx.join("torch/radarloc_random.safetensors"),
        dir.join(radarloc_experiments::train_radar::WEIGHTS_FILE),
    )?;
    std::fs::write(
        dir.join(radarloc_experiments::train_radar::CONFIG_FILE),
        format!("network = \"{network}\"\n[input]\n{input}\n"),
    )?;
    Ok(())
}

#[test]
fn a_run_with_canonical_phase_embeds_rolled_scans_identically() -> anyhow::Result<()> {
    let Some(fx) = fixtures() else { return Ok(()) };
    let tmp = tempfile::tempdir()?;
    let t = tmp.path();
    // One fixture scan and its copies rolled by 7 and 100 azimuth columns.
    let scans = t.join("scans");
    std::fs::create_dir(&scans)?;
    let png = fx.join("opencv/mulran_1567410201812840928_384x128.png");
    let img = read_downsampled(&png, INPUT_WIDTH, INPUT_HEIGHT)?;
    for (name, roll) in [("a.png", 0), ("b.png", 7), ("c.png", 100)] {
        radarloc_polar::write_polar_png_atomic(
            &scans.join(name),
            &radarloc_polar::roll_azimuth(&img, roll),
        )?;
    }
    let mut diffs = Vec::new();
    for canonical in [true, false] {
        let run = t.join(format!("run-{canonical}"));
        fake_run(
            &run,
            &fx,
            &format!("width = 384\nheight = 64\ncanonical_phase = {canonical}"),
            "radarloc",
        )?;
        let out = t.join(format!("d-{canonical}.npy"));
        let opts = EmbedOptions::from_run(&run, EmbedInput::Images(scans.clone()), out.clone(), 2)?;
        assert_eq!(opts.preprocess.height, 64);
        assert_eq!(opts.preprocess.canonical_period, canonical.then_some(32));
        let s = embed_radar(&opts)?;
        assert_eq!((s.count, s.dim), (3, 256));
        let d = Tensor::read_npy(&out)?;
        let a = d.narrow(0, 0, 1)?;
        let worst = [1, 2]
            .iter()
            .map(|&k| rel_to_max(&d.narrow(0, k, 1)?, &a))
            .collect::<anyhow::Result<Vec<f64>>>()?
            .into_iter()
            .fold(0.0, f64::max);
        eprintln!("canonical_phase = {canonical}: rolled vs unrolled rel_to_max {worst:.2e}");
        diffs.push(worst);
    }
    assert!(diffs[0] < 1e-5, "{diffs:?}");
    assert!(diffs[1] > 1e-3, "{diffs:?}");

    // A tensor input cannot be canonicalised; a VGG run is not RadarLoc.
    let run = t.join("run-true");
    let opts = EmbedOptions::from_run(
        &run,
        EmbedInput::Tensor(fx.join("torch/inputs.safetensors")),
        t.join("x.npy"),
        2,
    )?;
    let e = embed_radar(&opts).unwrap_err().to_string();
    assert!(e.contains("--images"), "{e}");
    let vgg = t.join("vgg");
    fake_run(&vgg, &fx, "width = 96\nheight = 32", "vgg16-netvlad")?;
    let e = EmbedOptions::from_run(&vgg, EmbedInput::Images(scans), t.join("y.npy"), 2)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("vgg16-netvlad") && e.contains("config.toml"),
        "{e}"
    );
    Ok(())
}
