//! `dsmtiles ortho` as a user runs it: the real binary on synthetic scenes (and on the
//! Pléiades pair where `../shared` has it), checked against GDAL's own RPC
//! orthorectification (`gdalwarp -rpc -to RPC_DEM=…`) and against the other views.

use std::path::{Path, PathBuf};
use std::process::Command;

use gdal::Metadata;

mod common;
use common::{dsmtiles, pleiades_data, read, succeed, Raster};

fn fail(args: &[&str]) -> String {
    let out = dsmtiles(args);
    assert!(!out.status.success(), "{args:?} succeeded");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    stderr
}

fn path(p: &Path) -> String {
    p.display().to_string()
}

/// A one-pass scene (same sun and objects in every view), so that the views' orthophotos
/// agree wherever both see the ground.
fn simulate(dir: &Path) -> PathBuf {
    let scene = dir.join("scene");
    succeed(&[
        "sim",
        "--out",
        &path(&scene),
        "--seed",
        "2",
        "--views",
        "3",
        "--size",
        "384",
        "--same-pass",
    ]);
    scene
}

/// GDAL's orthorectification of `image` on `dsm`'s grid: exact transformer, bilinear.
fn gdalwarp_rpc_dem(image: &Path, dsm: &Path, out: &Path) -> Raster {
    let grid = read(dsm);
    let gt = grid.geotransform;
    let (w, h) = grid.size;
    let (x1, y0) = (gt[0] + w as f64 * gt[1], gt[3] + h as f64 * gt[5]);
    let run = Command::new("gdalwarp")
        .args(["-q", "-rpc", "-et", "0", "-r", "bilinear", "-ot", "Float32"])
        .args(["-dstnodata", "nan", "-to"])
        .arg(format!("RPC_DEM={}", dsm.display()))
        .args(["-t_srs", &grid.srs_wkt, "-te"])
        .args([gt[0], y0, x1, gt[3]].map(|v| v.to_string()))
        .args(["-ts", &w.to_string(), &h.to_string()])
        .arg(image)
        .arg(out)
        .output()
        .expect("running gdalwarp");
    // It also says, harmlessly, that it cannot suggest output bounds of its own.
    assert!(
        run.status.success(),
        "gdalwarp: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    read(out)
}

fn median(mut v: Vec<f32>) -> f32 {
    assert!(!v.is_empty());
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f32::total_cmp).1
}

fn correlation(a: &[f32], b: &[f32]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (
        a.iter().map(|&v| v as f64).sum::<f64>() / n,
        b.iter().map(|&v| v as f64).sum::<f64>() / n,
    );
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (&x, &y) in a.iter().zip(b) {
        let (dx, dy) = (x as f64 - ma, y as f64 - mb);
        sab += dx * dy;
        saa += dx * dx;
        sbb += dy * dy;
    }
    sab / (saa * sbb).sqrt()
}

fn valid(r: &Raster) -> usize {
    r.values.iter().filter(|v| v.is_finite()).count()
}

/// With the hidden cells kept, the orthophoto is GDAL's: the same cells, the same values.
#[test]
fn plain_orthorectification_is_gdalwarp_with_the_dsm() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate(dir.path());
    let (view, dsm) = (scene.join("view_00.tif"), scene.join("truth_dsm.tif"));
    let ours_path = dir.path().join("ortho.tif");
    succeed(&[
        "ortho",
        &path(&view),
        "--dsm",
        &path(&dsm),
        "--keep-hidden",
        "-o",
        &path(&ours_path),
    ]);
    let ours = read(&ours_path);
    let gdal = gdalwarp_rpc_dem(&view, &dsm, &dir.path().join("gdalwarp.tif"));
    assert_eq!(ours.size, gdal.size);
    assert_eq!(ours.geotransform, read(&dsm).geotransform);
    let common: Vec<usize> = (0..ours.values.len())
        .filter(|&i| ours.values[i].is_finite() && gdal.values[i].is_finite())
        .collect();
    assert!(
        common.len() > ours.values.len() / 3,
        "{} common cells",
        common.len()
    );
    let only_one = valid(&ours) + valid(&gdal) - 2 * common.len();
    assert!(
        only_one * 1000 < common.len(),
        "{only_one} cells valid in one orthophoto only ({} common)",
        common.len()
    );
    let worst = common
        .iter()
        .map(|&i| (ours.values[i] - gdal.values[i]).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 0.05, "largest difference from gdalwarp {worst}");
}

/// A true orthophoto leaves empty what an image cannot see; those cells, kept, show
/// something else than the other side's view (the ghosts), while the cells both views see
/// agree; the mosaic fills them from the other views and says which image gave each cell.
#[test]
fn true_orthophoto_masks_ghosts_and_the_mosaic_fills_them() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate(dir.path());
    let dsm = scene.join("truth_dsm.tif");
    let ortho = |view: &str, extra: &[&str], name: &str| {
        let out = dir.path().join(name);
        let view = scene.join(view);
        let mut args = vec![
            "ortho",
            view.to_str().unwrap(),
            "--dsm",
            dsm.to_str().unwrap(),
        ];
        args.extend(extra);
        args.extend(["-o", out.to_str().unwrap()]);
        succeed(&args);
        read(&out)
    };
    let fore = ortho("view_00.tif", &[], "fore.tif");
    let fore_kept = ortho("view_00.tif", &["--keep-hidden"], "fore_kept.tif");
    let aft = ortho("view_02.tif", &[], "aft.tif");
    let cells = fore.values.len();
    let hidden: Vec<usize> = (0..cells)
        .filter(|&i| fore.values[i].is_nan() && fore_kept.values[i].is_finite())
        .collect();
    assert!(
        hidden.len() * 100 > cells,
        "{} hidden of {cells}",
        hidden.len()
    );

    let both: Vec<usize> = (0..cells)
        .filter(|&i| fore.values[i].is_finite() && aft.values[i].is_finite())
        .collect();
    let pick = |r: &Raster, at: &[usize]| at.iter().map(|&i| r.values[i]).collect::<Vec<_>>();
    let seen_corr = correlation(&pick(&fore, &both), &pick(&aft, &both));
    let seen_diff = median(
        both.iter()
            .map(|&i| (fore.values[i] - aft.values[i]).abs())
            .collect(),
    );
    let ghosts: Vec<usize> = hidden
        .iter()
        .copied()
        .filter(|&i| aft.values[i].is_finite())
        .collect();
    assert!(
        ghosts.len() * 2 > hidden.len(),
        "the aft view sees most of what the fore hides"
    );
    let ghost_corr = correlation(&pick(&fore_kept, &ghosts), &pick(&aft, &ghosts));
    let ghost_diff = median(
        ghosts
            .iter()
            .map(|&i| (fore_kept.values[i] - aft.values[i]).abs())
            .collect(),
    );
    assert!(
        seen_corr > 0.85,
        "views agree where both see: correlation {seen_corr:.3}"
    );
    assert!(
        ghost_corr < 0.4,
        "hidden cells show something else: correlation {ghost_corr:.3}"
    );
    assert!(
        ghost_diff > 4.0 * seen_diff,
        "median differences: hidden {ghost_diff}, seen {seen_diff}"
    );

    let mosaic_path = dir.path().join("mosaic.tif");
    let sources_path = dir.path().join("sources.tif");
    let views: Vec<String> = (0..3)
        .map(|k| path(&scene.join(format!("view_0{k}.tif"))))
        .collect();
    let mut args: Vec<&str> = vec!["ortho"];
    args.extend(views.iter().map(String::as_str));
    args.extend([
        "--dsm",
        dsm.to_str().unwrap(),
        "--sources",
        sources_path.to_str().unwrap(),
    ]);
    args.extend(["-o", mosaic_path.to_str().unwrap()]);
    succeed(&args);
    let mosaic = read(&mosaic_path);
    let sources = read(&sources_path);
    assert!(valid(&mosaic) >= valid(&fore).max(valid(&aft)));
    let mut from = [0usize; 4];
    for i in 0..cells {
        let source = sources.values[i];
        assert_eq!(mosaic.values[i].is_finite(), source.is_finite(), "cell {i}");
        if !source.is_finite() {
            continue;
        }
        let k = source as usize;
        assert!((1..=3).contains(&k), "source {source}");
        from[k] += 1;
        let expected = match k {
            1 => fore.values[i],
            3 => aft.values[i],
            _ => continue,
        };
        assert_eq!(mosaic.values[i], expected, "cell {i} from image {k}");
    }
    // The near-nadir view_01 gives most cells; the others fill what it cannot see.
    assert!(from[2] > from[1] + from[3], "cells per image {from:?}");
    assert!(from[1] > 0 && from[3] > 0, "cells per image {from:?}");
    for (k, view) in ["view_00.tif", "view_01.tif", "view_02.tif"]
        .iter()
        .enumerate()
    {
        let item = sources
            .dataset
            .metadata_item(&format!("IMAGE_{}", k + 1), "");
        assert_eq!(item.as_deref(), Some(*view));
    }
    assert_eq!(
        mosaic
            .dataset
            .metadata_item("DSMTILES_IMAGES", "")
            .as_deref(),
        Some("view_00.tif,view_01.tif,view_02.tif")
    );
    assert_eq!(mosaic.srs_wkt, read(&dsm).srs_wkt);
}

/// A DSM above the EGM96 geoid lays the image where the same DSM above the ellipsoid does;
/// taken for ellipsoidal heights it would not.
#[test]
fn geoid_heights_are_turned_into_the_rpcs_ellipsoidal_ones() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate(dir.path());
    let views: Vec<String> = (0..3)
        .map(|k| path(&scene.join(format!("view_0{k}.tif"))))
        .collect();
    let dsm = |heights: &str| {
        let out = dir.path().join(format!("dsm_{heights}.tif"));
        let mut args: Vec<&str> = vec!["dsm"];
        args.extend(views.iter().map(String::as_str));
        args.extend([
            "--roi",
            "96,96,192,192",
            "--heights",
            heights,
            "-o",
            out.to_str().unwrap(),
        ]);
        succeed(&args);
        out
    };
    let (ellipsoid, geoid) = (dsm("ellipsoid"), dsm("egm96"));
    let ortho = |dsm: &Path, extra: &[&str], name: &str| {
        let out = dir.path().join(name);
        let mut args = vec!["ortho", views[0].as_str(), "--dsm", dsm.to_str().unwrap()];
        args.extend(extra);
        args.extend(["--keep-hidden", "-o", out.to_str().unwrap()]);
        succeed(&args);
        read(&out)
    };
    let reference = ortho(&ellipsoid, &[], "ellipsoid.tif");
    let from_geoid = ortho(&geoid, &[], "geoid.tif");
    let misread = ortho(&geoid, &["--dsm-heights", "ellipsoid"], "misread.tif");
    let differences = |other: &Raster| {
        median(
            (0..reference.values.len())
                .filter(|&i| reference.values[i].is_finite() && other.values[i].is_finite())
                .map(|i| (reference.values[i] - other.values[i]).abs())
                .collect(),
        )
    };
    let (same, wrong) = (differences(&from_geoid), differences(&misread));
    assert_eq!(valid(&reference), valid(&from_geoid));
    assert!(same < 0.5, "median difference {same}");
    assert!(
        wrong > 10.0 * same.max(0.1),
        "misread heights: median difference {wrong}"
    );
}

/// Coarser cells average the image over them rather than picking one pixel in four.
#[test]
fn coarser_cells_average_the_image() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate(dir.path());
    let (view, dsm) = (
        path(&scene.join("view_01.tif")),
        path(&scene.join("truth_dsm.tif")),
    );
    let (fine_path, coarse_path) = (dir.path().join("fine.tif"), dir.path().join("coarse.tif"));
    succeed(&[
        "ortho",
        &view,
        "--dsm",
        &dsm,
        "--keep-hidden",
        "-o",
        &path(&fine_path),
    ]);
    succeed(&[
        "ortho",
        &view,
        "--dsm",
        &dsm,
        "--keep-hidden",
        "--resolution",
        "2",
        "-o",
        &path(&coarse_path),
    ]);
    let (fine, coarse) = (read(&fine_path), read(&coarse_path));
    let quarter = |n: usize| (n as f64 / 4.0).round() as usize;
    assert_eq!(coarse.size, (quarter(fine.size.0), quarter(fine.size.1)));
    assert_eq!(coarse.geotransform[1], 2.0);
    assert_eq!(coarse.geotransform[0], fine.geotransform[0]);
    let (mut block_means, mut ours, mut one_pixel) = (Vec::new(), Vec::new(), Vec::new());
    for r in 0..fine.size.1 / 4 {
        for c in 0..fine.size.0 / 4 {
            let block: Vec<f32> = (0..16)
                .map(|k| fine.values[(4 * r + k / 4) * fine.size.0 + 4 * c + k % 4])
                .collect();
            let v = coarse.values[r * coarse.size.0 + c];
            if v.is_finite() && block.iter().all(|b| b.is_finite()) {
                block_means.push(block.iter().sum::<f32>() / 16.0);
                ours.push(v);
                one_pixel.push(block[5]);
            }
        }
    }
    assert!(ours.len() > 1000, "{} blocks", ours.len());
    let averaged = correlation(&ours, &block_means);
    let picked = correlation(&one_pixel, &block_means);
    assert!(averaged > 0.95, "correlation with 4×4 means {averaged:.3}");
    assert!(
        averaged > picked + 0.02,
        "averaged {averaged:.3}, one pixel {picked:.3}"
    );
}

/// Bad inputs are named, and nothing is written.
#[test]
fn bad_inputs_are_named_and_leave_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate(dir.path());
    let out_dir = dir.path().join("out");
    std::fs::create_dir(&out_dir).unwrap();
    let out = path(&out_dir.join("ortho.tif"));
    let (view, dsm) = (
        path(&scene.join("view_00.tif")),
        path(&scene.join("truth_dsm.tif")),
    );

    let missing = path(&dir.path().join("nowhere.tif"));
    assert!(fail(&["ortho", &view, "--dsm", &missing, "-o", &out]).contains("nowhere.tif"));
    // The truth DSM is no image: it has no RPC.
    let e = fail(&["ortho", &dsm, "--dsm", &dsm, "-o", &out]);
    assert!(e.contains("truth_dsm.tif") && e.contains("RPC"), "{e}");
    // A DSM 100 km away: no image sees it.
    let far = path(&dir.path().join("far.tif"));
    let g = read(&scene.join("truth_dsm.tif")).geotransform;
    let status = Command::new("gdal_translate")
        .args(["-q", "-a_ullr"])
        .args([g[0] + 1e5, g[3], g[0] + 1e5 + 100.0, g[3] - 100.0].map(|v| v.to_string()))
        .args([&dsm, &far])
        .status()
        .unwrap();
    assert!(status.success());
    let e = fail(&["ortho", &view, "--dsm", &far, "-o", &out]);
    assert!(e.contains("no image sees"), "{e}");
    // A DSM of nodata only.
    let empty = path(&dir.path().join("empty.tif"));
    let status = Command::new("gdal_create")
        .args([
            "-q", "-of", "GTiff", "-ot", "Float32", "-outsize", "64", "64",
        ])
        .args([
            "-burn",
            "-9999",
            "-a_nodata",
            "-9999",
            "-a_srs",
            "EPSG:32740",
            "-a_ullr",
        ])
        .args([g[0], g[3], g[0] + 32.0, g[3] - 32.0].map(|v| v.to_string()))
        .arg(&empty)
        .status()
        .unwrap();
    assert!(status.success());
    let e = fail(&["ortho", &view, "--dsm", &empty, "-o", &out]);
    assert!(e.contains("no heights"), "{e}");
    let e = fail(&[
        "ortho",
        &view,
        "--dsm",
        &dsm,
        "--resolution",
        "0",
        "-o",
        &out,
    ]);
    assert!(e.contains("--resolution"), "{e}");
    let e = fail(&[
        "ortho",
        &view,
        "--dsm",
        &dsm,
        "--resolution",
        "0.01",
        "-o",
        &out,
    ]);
    assert!(e.contains("cells") && e.contains("--resolution"), "{e}");
    let e = fail(&["ortho", &view, "--dsm", &dsm, "--sources", &out, "-o", &out]);
    assert!(e.contains("same file"), "{e}");
    let nowhere = path(&dir.path().join("no/such/folder/ortho.tif"));
    let e = fail(&["ortho", &view, "--dsm", &dsm, "-o", &nowhere]);
    assert!(e.contains("does not exist"), "{e}");
    let e = fail(&["ortho", &view, "--dsm", &dsm, "-o", &path(&out_dir)]);
    assert!(e.contains("is a directory"), "{e}");
    let left: Vec<_> = std::fs::read_dir(&out_dir).unwrap().collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

/// On the real Pléiades pair, against the DSM another pipeline made (s2p's, heights above
/// the ellipsoid, saying nothing about it): GDAL's orthophoto, and a true one that hides
/// the facades' far side.
#[test]
fn pleiades_orthophoto_is_gdalwarps_and_hides_what_the_view_cannot_see() {
    let Some(data) = pleiades_data().map(|d| d.join("pair")) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let (image, dsm) = (data.join("img_01.tif"), data.join("s2p_dsm.tif"));
    let (kept_path, true_path) = (dir.path().join("kept.tif"), dir.path().join("true.tif"));
    succeed(&[
        "ortho",
        &path(&image),
        "--dsm",
        &path(&dsm),
        "--keep-hidden",
        "-o",
        &path(&kept_path),
    ]);
    succeed(&[
        "ortho",
        &path(&image),
        "--dsm",
        &path(&dsm),
        "-o",
        &path(&true_path),
    ]);
    let (kept, true_ortho) = (read(&kept_path), read(&true_path));
    let gdal = gdalwarp_rpc_dem(&image, &dsm, &dir.path().join("gdalwarp.tif"));
    let common: Vec<usize> = (0..kept.values.len())
        .filter(|&i| kept.values[i].is_finite() && gdal.values[i].is_finite())
        .collect();
    // GDAL leaves out the cells beside the DSM's voids (it interpolates the DSM).
    assert!(common.len() > 300_000, "{} common cells", common.len());
    let close = common
        .iter()
        .filter(|&&i| (kept.values[i] - gdal.values[i]).abs() < 0.5)
        .count();
    assert!(
        close * 1000 >= common.len() * 995,
        "{close} of {} within 0.5",
        common.len()
    );
    let hidden = valid(&kept) - valid(&true_ortho);
    assert!(
        hidden > 0 && hidden * 20 < valid(&kept),
        "{hidden} hidden of {}",
        valid(&kept)
    );
}
