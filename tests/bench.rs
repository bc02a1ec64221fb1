//! `gruppo bench`'s workloads: the single env and the vectorized envs see the same actions.
use gruppo::bench::spread_actions;

#[test]
fn every_env_sees_each_pool_vector_once_per_cycle() {
    let pool: Vec<Vec<f32>> = (0..12).map(|k| vec![k as f32, -(k as f32)]).collect();
    for n in [1, 3, 5, 12, 16] {
        let rows = spread_actions(&pool, n);
        assert_eq!(rows.len(), pool.len());
        for i in 0..n {
            let mut seen: Vec<f32> = rows.iter().map(|r| r[2 * i]).collect();
            // Env i starts at its own offset and takes the pool in order from there.
            let start = seen[0] as usize;
            assert_eq!(start, i * pool.len() / n, "{n} envs, env {i}");
            for (k, &v) in seen.iter().enumerate() {
                assert_eq!(v as usize, (start + k) % pool.len());
                assert_eq!(rows[k][2 * i + 1], -v, "a vector stays whole");
            }
            seen.sort_by(f32::total_cmp);
            assert_eq!(seen, (0..12).map(|k| k as f32).collect::<Vec<_>>());
        }
    }
}
