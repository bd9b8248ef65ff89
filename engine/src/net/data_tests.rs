//! Loader tests on tiny fixtures written here in each format.

use std::path::Path;

use super::data::images::{read_pfm, read_png_gray, read_tiff_gray};
use super::data::kitti::{KittiSource, KittiYear};
use super::data::satellite::SatelliteSource;
use super::data::sceneflow::SceneFlowSource;
use super::data::synthetic::{scene, SyntheticSpec};
use super::data::{SourceSpec, StereoSource};

/// PFM with rows written bottom to top; `value(x, y)` is the value at image row `y`.
pub fn write_pfm(
    path: &Path,
    w: usize,
    h: usize,
    little: bool,
    value: impl Fn(usize, usize) -> f32,
) {
    let scale = if little { "-1.0" } else { "1.0" };
    let mut bytes = format!("Pf\n{w} {h}\n{scale}\n").into_bytes();
    for row in (0..h).rev() {
        for x in 0..w {
            let v = value(x, row);
            bytes.extend(if little {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            });
        }
    }
    std::fs::write(path, bytes).unwrap();
}

pub fn write_png(
    path: &Path,
    w: usize,
    h: usize,
    color: png::ColorType,
    depth: png::BitDepth,
    samples: &[u16],
) {
    let file = std::fs::File::create(path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w as u32, h as u32);
    enc.set_color(color);
    enc.set_depth(depth);
    let mut writer = enc.write_header().unwrap();
    let bytes: Vec<u8> = match depth {
        png::BitDepth::Sixteen => samples.iter().flat_map(|v| v.to_be_bytes()).collect(),
        _ => samples.iter().map(|&v| v as u8).collect(),
    };
    writer.write_image_data(&bytes).unwrap();
}

pub fn write_tiff_f32(path: &Path, w: usize, h: usize, data: &[f32]) {
    let file = std::fs::File::create(path).unwrap();
    let mut enc = tiff::encoder::TiffEncoder::new(file).unwrap();
    enc.write_image::<tiff::encoder::colortype::Gray32Float>(w as u32, h as u32, data)
        .unwrap();
}

pub fn write_tiff_u16(path: &Path, w: usize, h: usize, data: &[u16]) {
    let file = std::fs::File::create(path).unwrap();
    let mut enc = tiff::encoder::TiffEncoder::new(file).unwrap();
    enc.write_image::<tiff::encoder::colortype::Gray16>(w as u32, h as u32, data)
        .unwrap();
}

#[test]
fn pfm_is_read_top_row_first_in_both_byte_orders() {
    let dir = tempfile::tempdir().unwrap();
    for little in [true, false] {
        let p = dir.path().join(format!("d{little}.pfm"));
        write_pfm(&p, 3, 2, little, |x, y| (10 * y + x) as f32 + 0.5);
        let img = read_pfm(&p).unwrap();
        assert_eq!((img.width, img.height), (3, 2));
        assert_eq!(*img.get(2, 0), 2.5);
        assert_eq!(*img.get(1, 1), 11.5);
    }
    let bad = dir.path().join("bad.pfm");
    std::fs::write(&bad, b"Pf\n4 4\n-1.0\n\x00\x00").unwrap();
    let err = read_pfm(&bad).unwrap_err().to_string();
    assert!(
        err.contains("bad.pfm") && err.contains("truncated"),
        "{err}"
    );
}

#[test]
fn sceneflow_source_pairs_by_stem_and_converts_rgb_to_luma() {
    let dir = tempfile::tempdir().unwrap();
    let (l, r, d) = (
        dir.path().join("left"),
        dir.path().join("right"),
        dir.path().join("disparity"),
    );
    for p in [&l, &r, &d] {
        std::fs::create_dir_all(p).unwrap();
    }
    // 2×1 RGB: a pure red pixel and a gray one.
    let rgb = [255, 0, 0, 80, 80, 80];
    write_png(
        &l.join("0006.png"),
        2,
        1,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &rgb,
    );
    write_png(
        &r.join("0006.png"),
        2,
        1,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &rgb,
    );
    write_pfm(&d.join("0006.pfm"), 2, 1, true, |x, _| 3.0 + x as f32);
    write_pfm(&d.join("0007.pfm"), 2, 1, true, |_, _| 1.0); // no images: skipped
    let src = SceneFlowSource::new(&l, &r, &d).unwrap();
    assert_eq!(src.len(), 1);
    let s = src.load(0).unwrap();
    assert!((s.left.data[0] - 0.299 * 255.0).abs() < 1e-3);
    assert_eq!(s.left.data[1], 80.0);
    assert_eq!(s.disparity.data, vec![3.0, 4.0]);
    let empty = tempfile::tempdir().unwrap();
    let err = SceneFlowSource::new(&l, &r, empty.path())
        .unwrap_err()
        .to_string();
    assert!(err.contains("no SceneFlow samples"), "{err}");
}

#[test]
fn kitti_disparity_is_value_over_256_with_zero_as_missing() {
    let dir = tempfile::tempdir().unwrap();
    for sub in ["image_2", "image_3", "disp_occ_0"] {
        std::fs::create_dir_all(dir.path().join(sub)).unwrap();
    }
    let name = "000000_10.png";
    write_png(
        &dir.path().join("image_2").join(name),
        3,
        1,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        &[1, 2, 3],
    );
    write_png(
        &dir.path().join("image_3").join(name),
        3,
        1,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        &[4, 5, 6],
    );
    write_png(
        &dir.path().join("disp_occ_0").join(name),
        3,
        1,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &[0, 3200, 65535],
    );
    let src = KittiSource::new(dir.path(), KittiYear::Y2015).unwrap();
    let s = src.load(0).unwrap();
    assert!(s.disparity.data[0].is_nan());
    assert_eq!(s.disparity.data[1], 12.5);
    assert!((s.disparity.data[2] - 65535.0 / 256.0).abs() < 1e-4);
    assert_eq!(s.right.data, vec![4.0, 5.0, 6.0]);
    let err = KittiSource::new(dir.path(), KittiYear::Y2012)
        .unwrap_err()
        .to_string();
    assert!(err.contains("disp_occ"), "{err}");
    let corrupt = dir.path().join("image_2").join("x.png");
    std::fs::write(&corrupt, b"not a png").unwrap();
    let err = read_png_gray(&corrupt).unwrap_err().to_string();
    assert!(err.contains("x.png") && err.contains("PNG"), "{err}");
}

#[test]
fn satellite_manifest_lists_tiff_windows() {
    let dir = tempfile::tempdir().unwrap();
    write_tiff_u16(&dir.path().join("ref.tif"), 2, 2, &[100, 200, 300, 400]);
    write_tiff_u16(&dir.path().join("tgt.tif"), 2, 2, &[1, 2, 3, 4]);
    write_tiff_f32(
        &dir.path().join("disp.tif"),
        2,
        2,
        &[1.5, f32::NAN, 7.25, 0.0],
    );
    let manifest = dir.path().join("manifest.json");
    std::fs::write(
        &manifest,
        r#"{"version": 1, "windows": [{"id": "w0", "reference": "ref.tif", "target": "tgt.tif", "disparity": "disp.tif"}]}"#,
    )
    .unwrap();
    let src = SourceSpec::Satellite {
        manifest: manifest.clone(),
    }
    .open()
    .unwrap();
    assert_eq!(src.len(), 1);
    let s = src.load(0).unwrap();
    assert_eq!(s.left.data, vec![100.0, 200.0, 300.0, 400.0]);
    assert_eq!(s.disparity.data[2], 7.25);
    assert!(s.disparity.data[1].is_nan());
    assert_eq!(
        read_tiff_gray(&dir.path().join("tgt.tif")).unwrap().data[3],
        4.0
    );

    std::fs::write(&manifest, r#"{"version": 2, "windows": []}"#).unwrap();
    let err = SatelliteSource::from_manifest(&manifest)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("manifest.json") && err.contains("version 2"),
        "{err}"
    );
    std::fs::write(&manifest, r#"{"windows": 3"#).unwrap();
    let err = SatelliteSource::from_manifest(&manifest)
        .unwrap_err()
        .to_string();
    assert!(err.contains("not a satellite manifest"), "{err}");
    // A listed window whose file is missing is named when loaded.
    std::fs::write(
        &manifest,
        r#"{"version": 1, "windows": [{"reference": "gone.tif", "target": "tgt.tif", "disparity": "disp.tif"}]}"#,
    )
    .unwrap();
    let err = SatelliteSource::from_manifest(&manifest)
        .unwrap()
        .load(0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("gone.tif"), "{err}");
}

#[test]
fn synthetic_left_is_right_sampled_at_x_minus_d() {
    let spec = SyntheticSpec {
        width: 96,
        height: 48,
        max_disparity: 32.0,
        ..SyntheticSpec::default()
    };
    let s = scene(&spec, 5);
    let mut checked = 0;
    for y in 0..48 {
        for x in 0..96 {
            let d = *s.disparity.get(x, y);
            if !d.is_finite() {
                continue;
            }
            assert!(d >= spec.min_disparity && d < spec.max_disparity, "{d}");
            // Independent linear interpolation of the right image at x − d.
            let xs = x as f32 - d;
            let x0 = xs.floor() as usize;
            let t = xs - x0 as f32;
            let x1 = (x0 + 1).min(95);
            let expected = s.right.get(x0, y) * (1.0 - t) + s.right.get(x1, y) * t;
            assert!((s.left.get(x, y) - expected).abs() < 1e-3);
            checked += 1;
        }
    }
    assert!(checked > 96 * 48 / 2);
    // Deterministic per seed, different across seeds.
    assert_eq!(scene(&spec, 5).left.data, s.left.data);
    assert_ne!(scene(&spec, 6).left.data, s.left.data);
}
