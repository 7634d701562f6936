//! ICP on all 8 LM-O models (issue check): the scene is the model's depth image rendered
//! at a random pose (z-buffer rasteriser in tests/common), back-projected with the
//! object mask and normals from the depth neighbourhood; ICP starts from a 5° / 10 mm
//! perturbation and must converge to the ground truth.
use crate::common::*;
use dpod_geometry::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn icp_converges_on_all_lmo_models() {
    let Some(dir) = data_dir() else { return };
    let cam = Camera::lmo();
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    for &obj in &LMO_OBJECTS {
        let mesh = load_model(&dir, obj);
        for method in [IcpMethod::PointToPlane, IcpMethod::PointToPoint] {
            let gt = Pose::new(
                random_rotation(&mut rng),
                cam.unproject(DVec2::new(330.0, 230.0), rng.random_range(500.0..900.0)),
            );
            let depth =
                DepthImage::new(640, 480, render_depth(&mesh, &gt, &cam, 640, 480)).unwrap();
            let mask: Vec<bool> = depth.data.iter().map(|d| *d > 0.0).collect();
            let target = IcpTarget::from_depth(&depth, &cam, Some(&mask)).unwrap();
            let init = perturb(&mut rng, &gt, 5.0, 10.0);
            let src = front_facing_points(&mesh.vertices, &mesh.normals, &init).unwrap();
            // Point-to-point converges linearly (slowly): give it more iterations.
            let max_iterations = if method == IcpMethod::PointToPlane {
                30
            } else {
                150
            };
            // Tukey weighting discounts self-occluded front-facing points matched to the
            // wrong surface (with plain L2 the glue, obj 11, stalls at 1.4°).
            let kernel = RobustKernel::Tukey(5.0);
            let opts = IcpOptions {
                method,
                max_iterations,
                max_correspondence_distance: 15.0,
                kernel,
                ..Default::default()
            };
            let r = icp(&src, &target, &init, &opts).unwrap();
            let re0 = rotation_error_deg(&init.r, &gt.r);
            let re = rotation_error_deg(&r.pose.r, &gt.r);
            let te = (r.pose.t - gt.t).length();
            eprintln!(
                "obj {obj:2} {method:?}: re {re0:.2} -> {re:.3} deg, te {:.2} -> {te:.3} mm, fitness {:.3}, rmse {:.3} mm, {} it",
                (init.t - gt.t).length(),
                r.fitness,
                r.inlier_rmse,
                r.iterations
            );
            // Point-to-point keeps a small bias: model vertices and depth pixels sample the
            // surface differently.
            let (max_re, max_te) = if method == IcpMethod::PointToPlane {
                (0.5, 1.0)
            } else {
                (1.5, 2.0)
            };
            assert!(
                re < max_re && te < max_te,
                "obj {obj} {method:?} did not converge: {re} deg, {te} mm"
            );
            // Fitness / RMSE as good as at the ground truth (0 iterations from it).
            let at_gt = icp(
                &src,
                &target,
                &gt,
                &IcpOptions {
                    max_iterations: 0,
                    ..opts
                },
            )
            .unwrap();
            assert!(at_gt.iterations == 0 && at_gt.pose == gt);
            assert!(
                r.fitness > at_gt.fitness - 0.03 && r.inlier_rmse < at_gt.inlier_rmse + 0.3,
                "fitness {} vs {} at GT, rmse {} vs {}",
                r.fitness,
                at_gt.fitness,
                r.inlier_rmse,
                at_gt.inlier_rmse
            );
        }
    }
}
