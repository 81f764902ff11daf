//! The block normal generator behind [`crate::rng::BlockNormals`].
//!
//! A block of [`BLOCK`] normals is 8 interleaved lanes: lane `l` of block `b` owns Xoshiro256++
//! streams seeded from `(key, b, l)`, and normal `j` of the block is lane `j % 8`'s `j / 8`-th
//! accepted ziggurat draw. Each lane's values depend only on its own streams, so the AVX-512F
//! path (8 lanes per vector), the AVX2 path (two vectors of 4) and the scalar path (lanes one by
//! one) give bit-identical output, and a normal depends only on `(key, counter)`.
//!
//! The ziggurat is Marsaglia & Tsang's 256-layer one as `rand_distr` implements it (same tables,
//! same candidate layout): one u64 per candidate, low 8 bits the layer, upper 52 bits the uniform
//! in [-1, 1). The common case (98.5 %) is a multiply and a compare, done in SIMD without a
//! branch; a rejected candidate is finished (wedge, tail, further candidates) by scalar code
//! shared by every path, so the libm `exp`/`ln` results are the same too. The one deviation from
//! a textbook lane: each lane's first candidate of a step comes from its `main` stream and
//! everything after a rejection from its `fallback` stream (see [`Lanes`]), so the SIMD loop
//! never stops for a rejection.
//!
//! This file is self-contained (std, `core::arch` only) so the criterion bench can include it
//! with `#[path]` and time the private paths.

/// Normals per block (the measurement counters sharing one set of lane streams).
pub(crate) const BLOCK: usize = 4096;

/// Interleaved lanes per block.
pub(crate) const LANES: usize = 8;

/// Steps per block: one step draws one accepted normal from every lane.
const STEPS: usize = BLOCK / LANES;

/// Steps in [`Stream`]'s buffer (256 normals, 2 KiB).
const CHUNK_STEPS: usize = 32;

/// The 64-bit finaliser of SplitMix64 / MurmurHash3: a bijective bit mixer.
#[inline]
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The SplitMix64 increment (2^64 / golden ratio).
const GOLDEN: u64 = 0x9e37_79b9_7f4a_7c15;

/// The ziggurat's base-strip edge R = x_1 (where the tail starts).
const ZIG_R: f64 = 3.654_152_885_361_009;

/// The area V of every layer (Marsaglia & Tsang's 256-layer normal ziggurat).
#[cfg(test)]
const ZIG_V: f64 = 0.004_928_673_233_99;

/// Layer edges x_i, from x_0 = V/f(R) (the base strip) down to x_256 = 0: `rand_distr` 0.5's
/// `ZIG_NORM_X` (its ziggurat_tables.py output), checked against the recurrence in the tests.
#[rustfmt::skip]
static ZIG_X: [f64; 257] = [
    3.91075795953709, 3.654152885361009, 3.4492782985609645, 3.320244733839166,
    3.224575052047029, 3.14788928951715, 3.083526132001233, 3.0278377917686354,
    2.978603279880845, 2.9343668672078542, 2.894121053612348, 2.8571387308721325,
    2.822877396825325, 2.7909211740007858, 2.7609440052788226, 2.732685359042827,
    2.705933656121858, 2.680514643284522, 2.6562830375755024, 2.6331163936303246,
    2.6109105184875485, 2.589575986706995, 2.5690354526805366, 2.5492215503234608,
    2.530075232158517, 2.5115444416253423, 2.4935830412696807, 2.4761499396691433,
    2.4592083743333113, 2.4427253181989568, 2.426670984935726, 2.4110184138996855,
    2.3957431197804806, 2.380822795170626, 2.3662370567158186, 2.35196722737766,
    2.3379961487950314, 2.324308018869623, 2.31088825059985, 2.2977233489013296,
    2.284800802722946, 2.272108990226824, 2.259637095172218, 2.2473750329458078,
    2.235313384928328, 2.2234433400909057, 2.2117566428825444, 2.200245546609648,
    2.1889027716247207, 2.1777214677386416, 2.166695180352646, 2.1558178198750633,
    2.1450836340462036, 2.13448718284432, 2.1240233156878157, 2.113687150684934,
    2.103474055713147, 2.0933796311370503, 2.083399693996552, 2.0735302635169788,
    2.0637675478099564, 2.054107931648865, 2.044547965215733, 2.0350843537278087,
    2.025713947862033, 2.0164337349043717, 2.007240830558685, 1.9981324713565642,
    1.9891060076155713, 1.9801588968985984, 1.9712886979317696, 1.962493064942462,
    1.953769742382734, 1.945116560006754, 1.936531428273759, 1.9280123340507183,
    1.9195573365912288, 1.9111645637692822, 1.9028322085484464, 1.89455852566871,
    1.8863418285347764, 1.8781804862909777, 1.8700729210692368, 1.8620176053976323,
    1.8540130597581481, 1.8460578502831198, 1.8381505865807286, 1.8302899196806666,
    1.8224745400917832, 1.8147031759641676, 1.8069745913486934, 1.7992875845475802,
    1.79164098655001, 1.7840336595472763, 1.776464495522345, 1.768932414909078,
    1.7614363653167067, 1.753975320315455, 1.746548278279493, 1.739154261283669,
    1.7317923140507072, 1.7244615029457757, 1.7171609150155407, 1.709889657069006,
    1.702646854797614, 1.6954316519322385, 1.6882432094348587, 1.6810807047228233,
    1.6739433309237604, 1.6668302961592867, 1.6597408228557895, 1.6526741470806485,
    1.6456295179023603, 1.6386061967731111, 1.631603456932422, 1.6246205828305684,
    1.6176568695705342, 1.6107116223673337, 1.603784156023583, 1.5968737944202613,
    1.5899798700216485, 1.5831017233934714, 1.5762387027333329, 1.5693901634125345,
    1.5625554675284397, 1.555733983466555, 1.5489250854715355, 1.5421281532263476,
    1.5353425714388431, 1.5285677294350246, 1.521803020758293, 1.5150478427739924,
    1.508301596278572, 1.5015636851127065, 1.4948335157777184, 1.4881104970546544,
    1.4813940396253757, 1.4746835556950255, 1.467978458615231, 1.4612781625074078,
    1.4545820818855233, 1.4478896312776697, 1.441200224845798, 1.4345132760029464,
    1.4278281970272904, 1.4211443986723231, 1.4144612897724647, 1.4077782768433715,
    1.4010947636762026, 1.3944101509250713, 1.3877238356868846, 1.381035211072742,
    1.3743436657700305, 1.367648583594318, 1.3609493430301018, 1.3542453167594306,
    1.3475358711773593, 1.3408203658931521, 1.3340981532160836, 1.3273685776246247,
    1.32063097521773, 1.313884673146869, 1.3071289890273539, 1.3003632303274337,
    1.2935866937335176, 1.2867986644897864, 1.2799984157103332, 1.2731852076618437,
    1.2663582870146883, 1.2595168860601442, 1.2526602218912979, 1.245787495544998,
    1.2388978911020274, 1.231990574742445, 1.225064693752808, 1.2181193754817266,
    1.2111537262399112, 1.2041668301405601, 1.197157747875586, 1.1901255154228016,
    1.1830691426787607, 1.1759876120114898, 1.1688798767268338, 1.1617448594415742,
    1.1545814503558518, 1.1473885054167339, 1.1401648443639958, 1.132909248648337,
    1.1256204592112944, 1.118297174115063, 1.1109380460092495, 1.1035416794202682,
    1.0961066278476035, 1.0886313906495142, 1.0811144096988894, 1.0735540657878717,
    1.0659486747575067, 1.0582964833260065, 1.0505956645862071, 1.0428443131393705,
    1.0350404398286053, 1.0271819660307513, 1.0192667174605292, 1.0112924174349784,
    1.0032566795395914, 0.9951569996299431, 0.9869907470938463, 0.9787551552889378,
    0.9704473110588646, 0.9620641432176052, 0.9536024098755727, 0.9450586844625711,
    0.9364293402808969, 0.9277105333962348, 0.918898183643735, 0.909987953490769,
    0.9009752244551745, 0.8918550707267924, 0.8826222295789101, 0.8732710680824946,
    0.8637955455468269, 0.8541891710015606, 0.8444449549024237, 0.8345553540795188,
    0.8245122087452886, 0.8143066701280643, 0.8039291169826649, 0.7933690588331528,
    0.7826150232995888, 0.7716544242167394, 0.7604734064220832, 0.7490566620095817,
    0.7373872114258386, 0.7254461409013035, 0.7132122851820227, 0.7006618410975844,
    0.6877678927862577, 0.6744998228274365, 0.660822574234206, 0.6466957148843889,
    0.6320722363750246, 0.6168969899962355, 0.6011046177439404, 0.5846167660937223,
    0.567338257040473, 0.5491517023130268, 0.5299097206464951, 0.5094233295859334,
    0.48744396612175434, 0.46363433677176324, 0.43751840218666266, 0.40838913458800075,
    0.3751213328504657, 0.33573751918045946, 0.2861745917472605, 0.2152418959132738,
    0.0,
];
/// f(x_i) = exp(-x_i^2/2) of every layer edge (`rand_distr` 0.5's `ZIG_NORM_F`).
#[rustfmt::skip]
static ZIG_F: [f64; 257] = [
    0.000477467764586655, 0.001260285930498598, 0.002609072746106363, 0.004037972593371872,
    0.005522403299264754, 0.00705087547139211, 0.008616582769422917, 0.0102149714397311,
    0.011842757857943104, 0.013497450601780807, 0.015177088307982072, 0.01688008315259584,
    0.01860512127578335, 0.020351096230109354, 0.022117062707379922, 0.023902203305873237,
    0.025705804008632656, 0.027527235669693315, 0.02936593975823011, 0.03122141719202369,
    0.0330932194586887, 0.03498094146183307, 0.03688421568869115, 0.03880270740465692,
    0.04073611065607875, 0.04268414491661938, 0.044646552251446536, 0.046623094902089664,
    0.048613553216035145, 0.05061772386112179, 0.05263541827697365, 0.054666461325077916,
    0.05671069010639947, 0.058767952921137984, 0.060838108349751806, 0.06292102443797785,
    0.06501657797147044, 0.06712465382802399, 0.06924514439725027, 0.07137794905914197,
    0.07352297371424099, 0.07568013035919496, 0.07784933670237221, 0.08003051581494751,
    0.08222359581349568, 0.08442850957065466, 0.08664519445086778, 0.08887359206859423,
    0.09111364806670073, 0.09336531191302662, 0.09562853671335333, 0.09790327903921563,
    0.10018949876917202, 0.10248715894230627, 0.10479622562286706, 0.10711666777507288,
    0.10944845714721002, 0.11179156816424558, 0.11414597782825521, 0.11651166562603701,
    0.1188886134433457, 0.12127680548523544, 0.1236762282020514, 0.12608687022065035,
    0.12850872228047364, 0.13094177717412817, 0.13338602969216284, 0.13584147657175735,
    0.13830811644906432, 0.1407859498149683, 0.14327497897404712, 0.14577520800653793,
    0.14828664273312872, 0.15080929068241017, 0.15334316106083767, 0.15588826472506456,
    0.15844461415652022, 0.16101222343811766, 0.16359110823298295, 0.16618128576511007,
    0.16878277480185033, 0.17139559563815562, 0.17401977008249936, 0.17665532144440665,
    0.1793022745235304, 0.1819606556002165, 0.18463049242750454, 0.18731181422451693,
    0.19000465167119307, 0.1927090369043288, 0.1954250035148856, 0.1981525865465381,
    0.20089182249543133, 0.2036427493111215, 0.2064054063986793, 0.20917983462193565,
    0.21196607630785294, 0.2147641752520085, 0.21757417672517837, 0.2203961274810116,
    0.2232300757647896, 0.22607607132326488, 0.22893416541557748, 0.23180441082524852,
    0.2346868618732527, 0.23758157443217368, 0.2404886059414491, 0.243408015423712,
    0.24633986350223877, 0.2492842124195167, 0.25224112605694377, 0.25521066995567715,
    0.258192911338648, 0.2611879191337637, 0.26419576399831757, 0.26721651834463184,
    0.27025025636696, 0.2732970540696758, 0.27635698929678126, 0.2794301417627653,
    0.2825165930848494, 0.2856164268166581, 0.28872972848335393, 0.291856585618281,
    0.29499708780116257, 0.29815132669790134, 0.3013193961020341, 0.3045013919778963,
    0.30769741250555377, 0.3109075581275637, 0.31413193159763014, 0.3173706380312224,
    0.32062378495823013, 0.323891482377732, 0.3271738428149586, 0.3304709813805371,
    0.3337830158321085, 0.3371100666384128, 0.34045225704594545, 0.34380971314829134,
    0.3471825639582515, 0.3505709414828812, 0.35397498080156925, 0.3573948201472905,
    0.36083060099117575, 0.3642824681305496, 0.3677505697805962, 0.37123505766982134,
    0.3747360871394914, 0.3782538172472381, 0.38178841087503135, 0.38534003484173396,
    0.3889088600204646, 0.39249506146101076, 0.3960988185175471, 0.39972031498193167,
    0.4033597392228689, 0.40701728433124795, 0.4106931482719832, 0.4143875340427068,
    0.4181006498396846, 0.4218327092313533, 0.4255839313399006, 0.4293545410313415,
    0.43314476911457406, 0.4369548525499293, 0.4407850346677699, 0.44463556539772775,
    0.44850670150921407, 0.4523987068638825, 0.45631185268077357, 0.4602464178149235,
    0.46420268905027884, 0.46818096140782217, 0.47218153846988326, 0.4762047327216838,
    0.4802508659112497, 0.4843202694289116, 0.48841328470771206, 0.49253026364614866,
    0.4966715690547963, 0.5008375751284821, 0.5050286679458288, 0.5092452459981361,
    0.513487720749743, 0.5177565172322006, 0.5220520746747949, 0.5263748471741867,
    0.5307253044061939, 0.5351039323830196, 0.5395112342595446, 0.5439477311926499,
    0.5484139632579211, 0.5529104904285199, 0.5574378936214863, 0.5619967758172779,
    0.5665877632589518, 0.571211506738075, 0.5758686829752105, 0.5805599961036835,
    0.5852861792663003, 0.590047996335792, 0.5948462437709913, 0.5996817526221677,
    0.6045553907005495, 0.6094680649288954, 0.6144207238920768, 0.6194143606090392,
    0.6244500155502742, 0.6295287799281283, 0.63465179929096, 0.639820277456439,
    0.6450354808242519, 0.6502987431142946, 0.6556114705832247, 0.6609751477802414,
    0.6663913439123806, 0.6718617199007664, 0.6773880362225131, 0.6829721616487914,
    0.6886160830085271, 0.6943219161300326, 0.7000919181404901, 0.7059285013367974,
    0.7118342488823585, 0.7178119326349014, 0.7238645334728816, 0.7299952645658024,
    0.7362075981312667, 0.7425052963446362, 0.7488924472237267, 0.7553735065117545,
    0.7619533468415465, 0.7686373158033348, 0.7754313049861383, 0.7823418326598619,
    0.7893761435711986, 0.7965423304282546, 0.8038494831763895, 0.8113078743182199,
    0.8189291916094148, 0.8267268339520942, 0.8347162929929304, 0.8429156531184411,
    0.8513462584651237, 0.8600336212030086, 0.8690086880437932, 0.8783096558161468,
    0.8879846607633999, 0.898095921906304, 0.9087264400605629, 0.9199915050483602,
    0.9320600759689902, 0.945198953453078, 0.9598790918124159, 0.9771017012827313,
    1.0,
];

/// Per layer `i ≥ 1`, for the wedge squeeze: the chord's slope (f_i − f_{i+1})/(x_i − x_{i+1})
/// and half the bound on |f''| over the wedge (see [`wedge_accepts`]), with a 1e-9 relative
/// margin. Computed at compile time so a rejection pays no division.
static ZIG_WEDGE: [[f64; 2]; 256] = {
    let mut w = [[0.0; 2]; 256];
    let mut i = 1;
    while i < 256 {
        let (a, b, fa, fb) = (ZIG_X[i + 1], ZIG_X[i], ZIG_F[i + 1], ZIG_F[i]);
        let (low, high) = (1.0 - a * a, b * b - 1.0);
        let bound = if low > high { low } else { high };
        w[i] = [(fb - fa) / (b - a), 0.5 * bound * fa * (1.0 + 1e-9)];
        i += 1;
    }
    w
};

/// Xoshiro256++ states of 8 lanes, word-major (`s[w][l]` is word `w` of lane `l`) so a SIMD
/// path loads one word of all lanes as one vector.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Xoshiro8 {
    s: [[u64; LANES]; 4],
}

impl Xoshiro8 {
    /// Lane `l` seeded from `seed(l)` by SplitMix64.
    fn new(seed: impl Fn(u64) -> u64) -> Self {
        let mut s = [[0u64; LANES]; 4];
        for l in 0..LANES {
            let lane_seed = seed(l as u64);
            // The four words are four distinct SplitMix64 outputs (mix64 is a bijection), so at
            // most one is zero: never the all-zero state Xoshiro cannot leave.
            for (w, word) in s.iter_mut().enumerate() {
                word[l] = mix64(lane_seed.wrapping_add((w as u64 + 1).wrapping_mul(GOLDEN)));
            }
        }
        Self { s }
    }

    /// The next u64 of lane `l`.
    #[inline(always)]
    fn next_u64(&mut self, l: usize) -> u64 {
        let s = &mut self.s;
        let result = s[0][l]
            .wrapping_add(s[3][l])
            .rotate_left(23)
            .wrapping_add(s[0][l]);
        let t = s[1][l] << 17;
        s[2][l] ^= s[0][l];
        s[3][l] ^= s[1][l];
        s[1][l] ^= s[2][l];
        s[0][l] ^= s[3][l];
        s[2][l] ^= t;
        s[3][l] = s[3][l].rotate_left(45);
        result
    }
}

/// The streams of the 8 lanes of one block. Lane `l` owns two: `main` gives exactly one
/// candidate per step, `fallback` everything a rejected candidate needs after it (wedge and tail
/// uniforms, further candidates). Keeping the fallback draws off the main stream lets the SIMD
/// paths finish the rejected ~1.5 % after a run of steps instead of stopping the vector loop
/// for each (measured here: stopping made the AVX-512 path 1.45 ns per normal instead of 0.95).
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Lanes {
    main: Xoshiro8,
    fallback: Xoshiro8,
}

impl Lanes {
    /// The lane streams of block `block` under `key`.
    pub(crate) fn new(key: u64, block: u64) -> Self {
        let block_seed = mix64(key ^ mix64(block.wrapping_add(0x4f1b_bcdc_bfa5_3e0b)));
        // Stream `n` (0–7 main, 8–15 fallback) of the block; distinct `n`, distinct seeds.
        let seed =
            |n: u64| mix64(block_seed.wrapping_add((n + 1).wrapping_mul(0xd1b5_4a32_d192_ed03)));
        Self {
            main: Xoshiro8::new(seed),
            fallback: Xoshiro8::new(|l| seed(l + LANES as u64)),
        }
    }
}

/// The candidate of one u64: layer `i`, the uniform `u` in [-1, 1) and `x = u·x_i`.
#[inline(always)]
fn candidate(bits: u64) -> (usize, f64, f64) {
    let i = (bits & 0xff) as usize;
    // Upper 52 bits as the mantissa of a float in [2, 4), minus 3 (as rand_distr does).
    let u = f64::from_bits((bits >> 12) | 0x4000_0000_0000_0000) - 3.0;
    (i, u, u * ZIG_X[i])
}

/// The common case, the same arithmetic the SIMD paths do: inside the layer's inner rectangle.
#[inline(always)]
fn fast_accept(bits: u64) -> Option<f64> {
    let (i, _, x) = candidate(bits);
    (x.abs() < ZIG_X[i + 1]).then_some(x)
}

/// A uniform in [0, 1) (52 bits), by the exponent trick: an integer-to-float conversion
/// (`cvtsi2sd`) would carry a false dependency on its register from one rejection to the next.
#[inline]
fn uniform01(bits: u64) -> f64 {
    f64::from_bits((bits >> 12) | 0x3ff0_0000_0000_0000) - 1.0
}

/// A uniform in (0, 1) (52 bits), for the logarithms of the tail.
#[inline]
fn open01(bits: u64) -> f64 {
    f64::from_bits((bits >> 12) | 0x3ff0_0000_0000_0000) - (1.0 - f64::EPSILON / 2.0)
}

#[cfg(test)]
thread_local! {
    /// Test-only tallies of the slow cases taken on this thread: [wedge tests, tail draws].
    static SLOW_CASES: std::cell::Cell<[u64; 2]> = const { std::cell::Cell::new([0; 2]) };
}

#[cfg(test)]
fn count_slow(case: usize) {
    SLOW_CASES.with(|c| {
        let mut v = c.get();
        v[case] += 1;
        c.set(v);
    });
}

/// Finishes a candidate `bits` of lane `l` that failed the fast test: the wedge or tail test,
/// then further candidates, all from the lane's fallback stream. Shared by every path.
///
/// A wedge test always draws the next candidate too (discarded if the wedge accepts), so that
/// the two usual outcomes — the wedge accepts, or the next candidate is in its rectangle — are
/// picked without an unpredictable branch (the wedge accepts about half the time).
#[cold]
#[inline(never)]
fn rejected(fallback: &mut Xoshiro8, l: usize, mut bits: u64) -> f64 {
    loop {
        let (i, u, x) = candidate(bits);
        if x.abs() < ZIG_X[i + 1] {
            return x;
        }
        if i == 0 {
            #[cfg(test)]
            count_slow(1);
            return tail(fallback, l, u);
        }
        #[cfg(test)]
        count_slow(0);
        let y = ZIG_F[i + 1] + (ZIG_F[i] - ZIG_F[i + 1]) * uniform01(fallback.next_u64(l));
        let next = fallback.next_u64(l);
        let in_wedge = wedge_accepts(i, x.abs(), y);
        let (j, _, x_next) = candidate(next);
        // Non-short-circuit `|` and a bit select: no branch on the coin flip `in_wedge`.
        if in_wedge | (x_next.abs() < ZIG_X[j + 1]) {
            let keep = u64::from(in_wedge).wrapping_neg();
            return f64::from_bits((x.to_bits() & keep) | (x_next.to_bits() & !keep));
        }
        bits = next;
    }
}

/// Whether the wedge point (|x|, y) of layer `i` (|x| in [x_{i+1}, x_i), y in (f_i, f_{i+1}])
/// lies under the density f(x) = exp(−x²/2).
///
/// f is within `gap` of the chord between the layer's edges, so only points within `gap` of
/// the chord need the `exp` (≈ 10 ns here, the largest cost of a rejection): linear
/// interpolation's error is at most (x − a)(b − x)/2 · max|f''|, and on [a, b]
/// |f''(t)| = |t² − 1|·f(t) ≤ max(1 − a², b² − 1)·f(a). The margin covers rounding.
#[inline]
fn wedge_accepts(i: usize, ax: f64, y: f64) -> bool {
    let (a, b, fa) = (ZIG_X[i + 1], ZIG_X[i], ZIG_F[i + 1]);
    let [slope, half_curvature] = ZIG_WEDGE[i];
    let chord = fa + slope * (ax - a);
    let gap = (ax - a) * (b - ax) * half_curvature + 1e-14;
    let d = y - chord;
    // One rarely taken, so predictable, branch; which side of the chord is a coin flip and
    // stays a value.
    if d.abs() < gap {
        y < (-ax * ax / 2.0).exp()
    } else {
        d < 0.0
    }
}

/// A draw from the tail |z| > R on the side of `u` (Marsaglia's exponential-rejection method).
fn tail(fallback: &mut Xoshiro8, l: usize, u: f64) -> f64 {
    loop {
        let x = open01(fallback.next_u64(l)).ln() / ZIG_R;
        let y = open01(fallback.next_u64(l)).ln();
        if -2.0 * y >= x * x {
            return if u < 0.0 { x - ZIG_R } else { ZIG_R - x };
        }
    }
}

/// A code path of the generator (every one gives the same bits).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Path {
    /// Lanes one by one, on any CPU.
    Scalar,
    /// Two vectors of 4 lanes (x86_64 with AVX2).
    Avx2,
    /// One vector of 8 lanes (x86_64 with AVX-512F).
    Avx512,
}

impl Path {
    /// Whether this CPU can run the path.
    pub(crate) fn available(self) -> bool {
        match self {
            Self::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The fastest path this CPU can run.
    pub(crate) fn best() -> Self {
        [Self::Avx512, Self::Avx2]
            .into_iter()
            .find(|p| p.available())
            .unwrap_or(Self::Scalar)
    }
}

/// Steps a SIMD path runs before finishing their rejected candidates (the outputs stay in L1).
#[cfg(target_arch = "x86_64")]
const RUN_STEPS: usize = 64;

// A run's steps fit the u64 bitmap of its rejections.
#[cfg(target_arch = "x86_64")]
const _: () = assert!(RUN_STEPS <= 64);

/// Draws one step (one normal per lane, lane `l` into slot `l`) per element of `out` through
/// `path`, or through the scalar path if this CPU cannot run `path`.
pub(crate) fn generate(path: Path, lanes: &mut Lanes, out: &mut [[f64; LANES]]) {
    #[cfg(target_arch = "x86_64")]
    {
        let kernel: Kernel = match path {
            Path::Avx512 if path.available() => x86::avx512,
            Path::Avx2 if path.available() => x86::avx2,
            _ => return scalar(lanes, out),
        };
        let mut accepted = [0u8; RUN_STEPS];
        for run in out.chunks_mut(RUN_STEPS) {
            let accepted = &mut accepted[..run.len()];
            let flagged = kernel(&mut lanes.main, run, accepted);
            finish_rejected(&mut lanes.fallback, run, accepted, flagged);
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = path;
        scalar(lanes, out)
    }
}

/// The scalar path: lanes one by one, each rejected candidate finished at once.
fn scalar(lanes: &mut Lanes, out: &mut [[f64; LANES]]) {
    for step in out {
        for (l, slot) in step.iter_mut().enumerate() {
            let bits = lanes.main.next_u64(l);
            *slot = match fast_accept(bits) {
                Some(x) => x,
                None => rejected(&mut lanes.fallback, l, bits),
            };
        }
    }
}

/// A SIMD kernel: draws `out.len()` ≤ [`RUN_STEPS`] steps of the main streams, writes each
/// lane's accepted normal or, where bit `l` of `accepted[k]` is clear, the rejected candidate's
/// u64 (as f64 bits) into `out[k][l]`, and returns the bitmap of the steps with a rejection.
#[cfg(target_arch = "x86_64")]
type Kernel = fn(&mut Xoshiro8, &mut [[f64; LANES]], &mut [u8]) -> u64;

/// Finishes the rejected candidates a [`Kernel`] left, steps in order (bitmap `flagged`), so
/// each lane's fallback draws come in the order the scalar path takes them.
#[cfg(target_arch = "x86_64")]
fn finish_rejected(
    fallback: &mut Xoshiro8,
    out: &mut [[f64; LANES]],
    accepted: &[u8],
    mut flagged: u64,
) {
    // Walking the bitmap, not testing every step: ~11 % of steps have a rejection, at random,
    // so a branch per step would mispredict on most of those.
    while flagged != 0 {
        let k = flagged.trailing_zeros() as usize;
        flagged &= flagged - 1;
        let (Some(step), Some(&mask)) = (out.get_mut(k), accepted.get(k)) else {
            break;
        };
        let mut pending = !mask;
        while pending != 0 {
            let l = pending.trailing_zeros() as usize;
            pending &= pending - 1;
            step[l] = rejected(fallback, l, step[l].to_bits());
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    //! The SIMD kernels: one branch-free pass of Xoshiro256++ steps and fast tests per run,
    //! writing each lane's accepted normal, or its rejected candidate's raw bits, in its slot.
    use super::{Xoshiro8, LANES, ZIG_X};
    use core::arch::x86_64::*;

    /// The AVX-512F kernel.
    #[allow(unsafe_code)]
    pub(super) fn avx512(
        main: &mut Xoshiro8,
        out: &mut [[f64; LANES]],
        accepted: &mut [u8],
    ) -> u64 {
        // SAFETY: `generate` picks this kernel only after `Path::Avx512.available()` detected
        // AVX-512F on this CPU.
        unsafe { avx512_impl(main, out, accepted) }
    }

    /// The AVX2 kernel.
    #[allow(unsafe_code)]
    pub(super) fn avx2(main: &mut Xoshiro8, out: &mut [[f64; LANES]], accepted: &mut [u8]) -> u64 {
        // SAFETY: `generate` picks this kernel only after `Path::Avx2.available()` detected AVX2
        // on this CPU.
        unsafe { avx2_impl(main, out, accepted) }
    }

    #[target_feature(enable = "avx512f")]
    #[inline]
    #[allow(unsafe_code)]
    fn load8(a: &[u64; 8]) -> __m512i {
        // SAFETY: `a` is 64 readable bytes; the load is unaligned.
        unsafe { _mm512_loadu_si512(a.as_ptr().cast()) }
    }

    #[target_feature(enable = "avx512f")]
    #[inline]
    #[allow(unsafe_code)]
    fn store8(a: &mut [u64; 8], v: __m512i) {
        // SAFETY: `a` is 64 writable bytes; the store is unaligned.
        unsafe { _mm512_storeu_si512(a.as_mut_ptr().cast(), v) }
    }

    #[target_feature(enable = "avx512f")]
    #[inline]
    #[allow(unsafe_code)]
    fn store8_pd(a: &mut [f64; 8], v: __m512d) {
        // SAFETY: `a` is 64 writable bytes; the store is unaligned.
        unsafe { _mm512_storeu_pd(a.as_mut_ptr(), v) }
    }

    /// `ZIG_X[idx]` and `ZIG_X[idx + 1]` of 8 layer indices.
    #[target_feature(enable = "avx512f")]
    #[inline]
    #[allow(unsafe_code)]
    fn edges8(idx: __m512i) -> (__m512d, __m512d) {
        let base = ZIG_X.as_ptr();
        // SAFETY: every index is `bits & 0xff` ≤ 255, so both gathers read inside the 257
        // elements of `ZIG_X` (the second from element 1 on).
        unsafe {
            (
                _mm512_i64gather_pd::<8>(idx, base.cast()),
                _mm512_i64gather_pd::<8>(idx, base.add(1).cast()),
            )
        }
    }

    #[target_feature(enable = "avx512f")]
    fn avx512_impl(main: &mut Xoshiro8, out: &mut [[f64; LANES]], accepted: &mut [u8]) -> u64 {
        let [mut s0, mut s1, mut s2, mut s3] = [0, 1, 2, 3].map(|w| load8(&main.s[w]));
        let layer = _mm512_set1_epi64(0xff);
        let exponent = _mm512_set1_epi64(0x4000_0000_0000_0000);
        let three = _mm512_set1_pd(3.0);
        let mut flagged = 0u64;
        for (k, (step, ok)) in out.iter_mut().zip(accepted).enumerate() {
            let bits = _mm512_add_epi64(_mm512_rol_epi64::<23>(_mm512_add_epi64(s0, s3)), s0);
            let t = _mm512_slli_epi64::<17>(s1);
            s2 = _mm512_xor_si512(s2, s0);
            s3 = _mm512_xor_si512(s3, s1);
            s1 = _mm512_xor_si512(s1, s2);
            s0 = _mm512_xor_si512(s0, s3);
            s2 = _mm512_xor_si512(s2, t);
            s3 = _mm512_rol_epi64::<45>(s3);

            let u = _mm512_sub_pd(
                _mm512_castsi512_pd(_mm512_or_si512(_mm512_srli_epi64::<12>(bits), exponent)),
                three,
            );
            let (xi, xn) = edges8(_mm512_and_si512(bits, layer));
            let x = _mm512_mul_pd(u, xi);
            let mask = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(_mm512_abs_pd(x), xn);
            store8_pd(
                step,
                _mm512_mask_blend_pd(mask, _mm512_castsi512_pd(bits), x),
            );
            *ok = mask;
            flagged |= u64::from(mask != 0xff) << (k % 64);
        }
        for (w, v) in [s0, s1, s2, s3].into_iter().enumerate() {
            store8(&mut main.s[w], v);
        }
        flagged
    }

    /// Word `w` of 4 lanes starting at lane `l0`.
    #[target_feature(enable = "avx2")]
    #[inline]
    #[allow(unsafe_code)]
    fn load4(a: &[u64; 8], l0: usize) -> __m256i {
        let half = &a[l0..l0 + 4];
        // SAFETY: `half` is 32 readable bytes; the load is unaligned.
        unsafe { _mm256_loadu_si256(half.as_ptr().cast()) }
    }

    #[target_feature(enable = "avx2")]
    #[inline]
    #[allow(unsafe_code)]
    fn store4(a: &mut [u64; 8], l0: usize, v: __m256i) {
        let half = &mut a[l0..l0 + 4];
        // SAFETY: `half` is 32 writable bytes; the store is unaligned.
        unsafe { _mm256_storeu_si256(half.as_mut_ptr().cast(), v) }
    }

    #[target_feature(enable = "avx2")]
    #[inline]
    #[allow(unsafe_code)]
    fn store4_pd(a: &mut [f64; 8], l0: usize, v: __m256d) {
        let half = &mut a[l0..l0 + 4];
        // SAFETY: `half` is 32 writable bytes; the store is unaligned.
        unsafe { _mm256_storeu_pd(half.as_mut_ptr(), v) }
    }

    /// `ZIG_X[idx]` and `ZIG_X[idx + 1]` of 4 layer indices.
    #[target_feature(enable = "avx2")]
    #[inline]
    #[allow(unsafe_code)]
    fn edges4(idx: __m256i) -> (__m256d, __m256d) {
        let base = ZIG_X.as_ptr();
        // SAFETY: every index is `bits & 0xff` ≤ 255, so both gathers read inside the 257
        // elements of `ZIG_X` (the second from element 1 on).
        unsafe {
            (
                _mm256_i64gather_pd::<8>(base.cast(), idx),
                _mm256_i64gather_pd::<8>(base.add(1).cast(), idx),
            )
        }
    }

    #[target_feature(enable = "avx2")]
    #[inline]
    fn rotl<const L: i32, const R: i32>(x: __m256i) -> __m256i {
        _mm256_or_si256(_mm256_slli_epi64::<L>(x), _mm256_srli_epi64::<R>(x))
    }

    /// One Xoshiro256++ step of 4 lanes `s`, then their slots (the accepted normal or the
    /// candidate's bits) and the accepted mask.
    #[target_feature(enable = "avx2")]
    #[inline]
    fn step4(s: &mut [__m256i; 4]) -> (__m256d, i32) {
        let [mut s0, mut s1, mut s2, mut s3] = *s;
        let bits = _mm256_add_epi64(rotl::<23, 41>(_mm256_add_epi64(s0, s3)), s0);
        let t = _mm256_slli_epi64::<17>(s1);
        s2 = _mm256_xor_si256(s2, s0);
        s3 = _mm256_xor_si256(s3, s1);
        s1 = _mm256_xor_si256(s1, s2);
        s0 = _mm256_xor_si256(s0, s3);
        s2 = _mm256_xor_si256(s2, t);
        s3 = rotl::<45, 19>(s3);
        *s = [s0, s1, s2, s3];

        let u = _mm256_sub_pd(
            _mm256_castsi256_pd(_mm256_or_si256(
                _mm256_srli_epi64::<12>(bits),
                _mm256_set1_epi64x(0x4000_0000_0000_0000),
            )),
            _mm256_set1_pd(3.0),
        );
        let (xi, xn) = edges4(_mm256_and_si256(bits, _mm256_set1_epi64x(0xff)));
        let x = _mm256_mul_pd(u, xi);
        let abs = _mm256_andnot_pd(_mm256_set1_pd(-0.0), x);
        let ok = _mm256_cmp_pd::<_CMP_LT_OQ>(abs, xn);
        (
            _mm256_blendv_pd(_mm256_castsi256_pd(bits), x, ok),
            _mm256_movemask_pd(ok),
        )
    }

    #[target_feature(enable = "avx2")]
    fn avx2_impl(main: &mut Xoshiro8, out: &mut [[f64; LANES]], accepted: &mut [u8]) -> u64 {
        let mut lo = [0, 1, 2, 3].map(|w| load4(&main.s[w], 0));
        let mut hi = [0, 1, 2, 3].map(|w| load4(&main.s[w], 4));
        let mut flagged = 0u64;
        for (k, (step, ok)) in out.iter_mut().zip(accepted).enumerate() {
            let (x_lo, ok_lo) = step4(&mut lo);
            let (x_hi, ok_hi) = step4(&mut hi);
            store4_pd(step, 0, x_lo);
            store4_pd(step, 4, x_hi);
            let mask = (ok_lo | (ok_hi << 4)) as u8;
            *ok = mask;
            flagged |= u64::from(mask != 0xff) << (k % 64);
        }
        for w in 0..4 {
            store4(&mut main.s[w], 0, lo[w]);
            store4(&mut main.s[w], 4, hi[w]);
        }
        flagged
    }
}

/// The normals of consecutive counters under one key: the engine of
/// [`crate::rng::BlockNormals`]. Normal `c` depends only on `(key, c)`.
#[derive(Clone, Debug)]
pub(crate) struct Stream {
    key: u64,
    path: Path,
    /// Block the lanes belong to.
    block: u64,
    lanes: Lanes,
    /// Steps of the block drawn so far.
    step: usize,
    /// Next normal of `buf`.
    pos: usize,
    /// Normals in `buf` (the last `len / LANES` steps drawn).
    len: usize,
    /// The latest chunk of normals, in counter order. A chunk, not a whole block: no
    /// allocation, and a read of a few normals does not pay for 4096.
    buf: [[f64; LANES]; CHUNK_STEPS],
}

impl Stream {
    /// The normals from `counter` on under `key`, through the fastest path of this CPU.
    pub(crate) fn new(key: u64, counter: u64) -> Self {
        Self::with_path(key, counter, Path::best())
    }

    /// As [`Stream::new`] through `path` (the scalar path if this CPU cannot run it).
    pub(crate) fn with_path(key: u64, counter: u64, path: Path) -> Self {
        let block = counter / BLOCK as u64;
        let mut s = Self {
            key,
            path,
            block,
            lanes: Lanes::new(key, block),
            step: 0,
            pos: 0,
            len: 0,
            buf: [[0.0; LANES]; CHUNK_STEPS],
        };
        // Starting inside a block: draw (and discard) the steps before the start, then the
        // chunk holding it if the start is not on a step boundary.
        let start = (counter % BLOCK as u64) as usize;
        while s.step < start / LANES {
            let n = (start / LANES - s.step).min(CHUNK_STEPS);
            generate(path, &mut s.lanes, &mut s.buf[..n]);
            s.step += n;
        }
        if !start.is_multiple_of(LANES) {
            s.refill();
            s.pos = start % LANES;
        }
        s
    }

    /// The normal of the next counter.
    #[inline(always)]
    pub(crate) fn next(&mut self) -> f64 {
        if self.pos == self.len {
            self.refill();
        }
        let z = self.buf.as_flattened()[self.pos];
        self.pos += 1;
        z
    }

    /// The normals of the next `out.len()` counters (the same values as that many `next`).
    pub(crate) fn fill(&mut self, out: &mut [f64]) {
        let mut at = 0;
        while at < out.len() {
            if self.pos < self.len {
                let n = (self.len - self.pos).min(out.len() - at);
                out[at..at + n].copy_from_slice(&self.buf.as_flattened()[self.pos..self.pos + n]);
                self.pos += n;
                at += n;
                continue;
            }
            if self.step == STEPS {
                self.next_block();
            }
            // Whole steps straight into `out`, skipping the copy through the buffer.
            let (steps, _) = out[at..].as_chunks_mut::<LANES>();
            let direct = steps.len().min(STEPS - self.step);
            if direct > 0 {
                generate(self.path, &mut self.lanes, &mut steps[..direct]);
                self.step += direct;
                at += direct * LANES;
            } else {
                self.refill();
            }
        }
    }

    /// Draws the next chunk of the block into the buffer (moving to the next block first if
    /// this one is used up).
    #[inline(never)]
    fn refill(&mut self) {
        if self.step == STEPS {
            self.next_block();
        }
        let n = CHUNK_STEPS.min(STEPS - self.step);
        generate(self.path, &mut self.lanes, &mut self.buf[..n]);
        self.step += n;
        self.pos = 0;
        self.len = n * LANES;
    }

    fn next_block(&mut self) {
        self.block = self.block.wrapping_add(1);
        self.lanes = Lanes::new(self.key, self.block);
        self.step = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The SIMD paths this CPU can run (each is compared with the scalar one).
    fn simd_paths() -> Vec<Path> {
        let paths: Vec<Path> = [Path::Avx2, Path::Avx512]
            .into_iter()
            .filter(|p| p.available())
            .collect();
        if paths.is_empty() {
            eprintln!("no SIMD path on this CPU: only the scalar path is tested");
        }
        paths
    }

    fn slow_cases() -> [u64; 2] {
        SLOW_CASES.with(|c| c.get())
    }

    /// 1 − Φ(x)·2 = erfc(x/√2) by Numerical Recipes' Chebyshev fit (fractional error < 1.2e-7
    /// everywhere, tails included): far below the KS and tail tolerances used here.
    fn erfc(x: f64) -> f64 {
        let z = x.abs();
        let t = 1.0 / (1.0 + 0.5 * z);
        let poly = -z * z - 1.265_512_23
            + t * (1.000_023_68
                + t * (0.374_091_96
                    + t * (0.096_784_18
                        + t * (-0.186_288_06
                            + t * (0.278_868_07
                                + t * (-1.135_203_98
                                    + t * (1.488_515_87
                                        + t * (-0.822_152_23 + t * 0.170_872_77))))))));
        let r = t * poly.exp();
        if x >= 0.0 {
            r
        } else {
            2.0 - r
        }
    }

    /// The standard normal CDF.
    fn phi(x: f64) -> f64 {
        0.5 * erfc(-x / std::f64::consts::SQRT_2)
    }

    /// 2^21 normals read through `fill` from counter 0 under a key from `seed`.
    fn draws(seed: u64) -> Vec<f64> {
        let mut z = vec![0.0; 1 << 21];
        Stream::new(mix64(seed ^ 0xabcd), 0).fill(&mut z);
        z
    }

    #[test]
    fn tables_match_the_defining_recurrence() {
        let f = |x: f64| (-x * x / 2.0).exp();
        let f_inv = |y: f64| (-2.0 * y.ln()).sqrt();
        let mut x = [0.0f64; 257];
        x[0] = ZIG_V / f(ZIG_R);
        x[1] = ZIG_R;
        for i in 2..256 {
            x[i] = f_inv(f(x[i - 1]) + ZIG_V / x[i - 1]);
        }
        for i in 0..257 {
            let rel = (x[i] - ZIG_X[i]).abs() / ZIG_X[i].max(1e-300);
            assert!(
                rel < 1e-13 || x[i] == ZIG_X[i],
                "x[{i}] {} vs {}",
                x[i],
                ZIG_X[i]
            );
            assert!((f(x[i]) - ZIG_F[i]).abs() < 1e-15, "f[{i}]");
        }
        assert_eq!(ZIG_X[256], 0.0);
        assert_eq!(ZIG_F[256], 1.0);
        // Layer areas: every strip x_i·(f(x_{i+1}) − f(x_i)) equals V.
        for i in 1..255 {
            let area = ZIG_X[i] * (ZIG_F[i + 1] - ZIG_F[i]);
            assert!((area - ZIG_V).abs() < 1e-12, "layer {i} area {area}");
        }
    }

    #[test]
    fn lanes_are_xoshiro256plusplus_with_distinct_nonzero_seeds() {
        use rand::{RngCore, SeedableRng};
        for (key, block) in [
            (0, 0),
            (1, 0),
            (0, 1),
            (u64::MAX, u64::MAX / 4096),
            (77, 12),
        ] {
            let lanes = Lanes::new(key, block);
            // The 16 streams of the block: 8 main, 8 fallback.
            let mut streams = [lanes.main, lanes.fallback];
            let words: Vec<[u64; 4]> = (0..2 * LANES)
                .map(|n| std::array::from_fn(|w| streams[n / LANES].s[w][n % LANES]))
                .collect();
            for (n, w) in words.iter().enumerate() {
                assert!(w.iter().any(|&x| x != 0), "stream {n} all zero");
                for (m, v) in words[..n].iter().enumerate() {
                    assert!(
                        (0..4).all(|k| v[k] != w[k]),
                        "streams {m} and {n} share a word"
                    );
                }
                let mut seed = [0u8; 32];
                for (k, chunk) in seed.chunks_exact_mut(8).enumerate() {
                    chunk.copy_from_slice(&w[k].to_le_bytes());
                }
                let mut reference = rand_xoshiro::Xoshiro256PlusPlus::from_seed(seed);
                let stream = &mut streams[n / LANES];
                for _ in 0..100 {
                    assert_eq!(stream.next_u64(n % LANES), reference.next_u64());
                }
            }
        }
        assert_ne!(Lanes::new(5, 0), Lanes::new(5, 1));
        assert_ne!(Lanes::new(5, 0), Lanes::new(6, 0));
    }

    #[test]
    fn simd_paths_match_scalar_bit_for_bit_including_wedges_and_tails() {
        let (mut wedges, mut tails, mut blocks) = (0, 0, 0);
        for key in [0, 1, 2, 0xdead_beef, u64::MAX] {
            for block in [0, 1, 2, 3, 1000, u64::MAX / 4096] {
                let mut lanes = Lanes::new(mix64(key), block);
                let mut reference = vec![[0.0; LANES]; STEPS];
                let before = slow_cases();
                scalar(&mut lanes, &mut reference);
                let after = slow_cases();
                wedges += after[0] - before[0];
                tails += after[1] - before[1];
                for path in simd_paths() {
                    let mut simd_lanes = Lanes::new(mix64(key), block);
                    let mut out = vec![[0.0; LANES]; STEPS];
                    // Uneven pieces: the split must not matter either.
                    let (a, rest) = out.split_at_mut(3);
                    generate(path, &mut simd_lanes, a);
                    let (b, c) = rest.split_at_mut(200);
                    generate(path, &mut simd_lanes, b);
                    generate(path, &mut simd_lanes, c);
                    for (j, (x, y)) in out
                        .as_flattened()
                        .iter()
                        .zip(reference.as_flattened())
                        .enumerate()
                    {
                        assert_eq!(
                            x.to_bits(),
                            y.to_bits(),
                            "{path:?} key {key} block {block} j {j}"
                        );
                    }
                    assert_eq!(simd_lanes, lanes, "{path:?} lane states");
                }
                blocks += 1;
            }
        }
        // The slow cases did occur: ≈ 1.5 % wedge tests and ≈ 1 tail per block.
        eprintln!("{blocks} blocks: {wedges} wedge tests, {tails} tail draws (scalar path)");
        assert!(wedges > 20 * blocks, "{wedges}");
        assert!(tails > blocks / 4, "{tails}");
    }

    #[test]
    fn stream_reads_do_not_depend_on_start_chunking_or_path() {
        let key = mix64(42);
        let n = 5 * BLOCK + 300;
        let mut reference = vec![0.0; n];
        let mut s = Stream::with_path(key, 0, Path::Scalar);
        for z in reference.iter_mut() {
            *z = s.next();
        }
        for path in [Path::Scalar, Path::Avx2, Path::Avx512] {
            let mut all = vec![0.0; n];
            Stream::with_path(key, 0, path).fill(&mut all);
            assert!(all
                .iter()
                .zip(&reference)
                .all(|(a, b)| a.to_bits() == b.to_bits()));
            for start in [1, 7, 8, 9, 4095, 4096, 4097, 3 * 4096 + 5, 2 * 4096 + 4088] {
                let mut s = Stream::with_path(key, start as u64, path);
                // Odd piece sizes through fill, then next.
                let mut at = start;
                for len in [0, 1, 5, 8, 13, 256, 4100, 3] {
                    let len = len.min(n - at);
                    let mut piece = vec![0.0; len];
                    s.fill(&mut piece);
                    for (k, z) in piece.iter().enumerate() {
                        assert_eq!(z.to_bits(), reference[at + k].to_bits(), "{path:?} {start}");
                    }
                    at += len;
                }
                while at < n {
                    assert_eq!(
                        s.next().to_bits(),
                        reference[at].to_bits(),
                        "{path:?} {start}"
                    );
                    at += 1;
                }
            }
        }
    }

    #[test]
    fn wedge_squeeze_agrees_with_the_exact_test() {
        // Every layer, a grid of points over its wedge (and hugging the curve): wherever the
        // squeeze decides, it decides as the exact comparison with exp does.
        let mut points = 0u64;
        for i in 1..256 {
            let (a, b, fa, fb) = (ZIG_X[i + 1], ZIG_X[i], ZIG_F[i + 1], ZIG_F[i]);
            for p in 0..200 {
                let ax = a + (b - a) * (p as f64 + 0.5) / 200.0;
                let f = (-ax * ax / 2.0).exp();
                let near = [
                    f,
                    f * (1.0 + 1e-12),
                    f * (1.0 - 1e-12),
                    f.next_up(),
                    f.next_down(),
                ];
                let grid = (0..200).map(|q| fb + (fa - fb) * (q as f64 + 0.5) / 200.0);
                for y in near.into_iter().chain(grid) {
                    assert_eq!(wedge_accepts(i, ax, y), y < f, "layer {i} x {ax} y {y}");
                    points += 1;
                }
            }
        }
        assert!(points > 10_000_000);
    }

    #[test]
    fn erfc_matches_known_values() {
        for (x, want) in [
            (0.0, 1.0),
            (0.5, 0.479_500_122_186_953_5),
            (1.0, 0.157_299_207_050_285_13),
            (2.0, 4.677_734_981_047_266e-3),
            (3.0, 2.209_049_699_858_544e-5),
            (-1.0, 1.842_700_792_949_715),
        ] {
            assert!((erfc(x) - want).abs() <= 1.2e-7 * want, "erfc({x})");
        }
        assert!((2.0 * phi(-3.0) - 0.002_699_796).abs() < 1e-9);
        assert!((2.0 * phi(-4.0) - 6.334_248e-5).abs() < 1e-10);
    }

    /// Mean, variance, skewness and excess kurtosis each within 5 standard errors (false-alarm
    /// rate 5.7e-7 per check, 2.3e-6 for the four, per seed).
    #[test]
    fn moments_of_2m_draws_are_standard_normal() {
        for seed in [1, 2] {
            let z = draws(seed);
            let n = z.len() as f64;
            let mean = z.iter().sum::<f64>() / n;
            let m = |p: i32| z.iter().map(|x| (x - mean).powi(p)).sum::<f64>() / n;
            let (m2, m3, m4) = (m(2), m(3), m(4));
            let skew = m3 / m2.powf(1.5);
            let kurt = m4 / (m2 * m2) - 3.0;
            eprintln!("seed {seed}: mean {mean:.2e} var {m2:.6} skew {skew:.2e} kurt {kurt:.2e}");
            assert!(mean.abs() < 5.0 / n.sqrt(), "mean {mean}");
            assert!((m2 - 1.0).abs() < 5.0 * (2.0 / n).sqrt(), "var {m2}");
            assert!(skew.abs() < 5.0 * (6.0 / n).sqrt(), "skew {skew}");
            assert!(kurt.abs() < 5.0 * (24.0 / n).sqrt(), "kurtosis {kurt}");
        }
    }

    /// One-sample Kolmogorov–Smirnov against Φ at false-alarm rate 1e-6 per seed
    /// (P(√n·D > t) ≈ 2·exp(−2t²)).
    #[test]
    fn kolmogorov_smirnov_against_phi() {
        for seed in [3, 4] {
            let mut z = draws(seed);
            z.sort_unstable_by(f64::total_cmp);
            let n = z.len() as f64;
            let d = z
                .iter()
                .enumerate()
                .map(|(i, &x)| {
                    let p = phi(x);
                    ((i + 1) as f64 / n - p).max(p - i as f64 / n)
                })
                .fold(0.0, f64::max);
            let t = ((2.0f64 / 1e-6).ln() / 2.0).sqrt();
            eprintln!(
                "seed {seed}: KS D = {d:.3e}, threshold {:.3e}",
                t / n.sqrt()
            );
            assert!(d * n.sqrt() < t, "D {d}");
        }
    }

    /// P(|z| > 3) and P(|z| > 4) within 5 binomial standard errors of the exact values
    /// (false-alarm rate 5.7e-7 per check).
    #[test]
    fn tail_frequencies_match_the_normal() {
        for seed in [5, 6] {
            let z = draws(seed);
            let n = z.len() as f64;
            for (k, p) in [(3.0, 0.002_699_796_063), (4.0, 6.334_248_366_6e-5)] {
                let hits = z.iter().filter(|x| x.abs() > k).count() as f64;
                let se = (p * (1.0 - p) / n).sqrt();
                eprintln!("seed {seed}: P(|z|>{k}) = {:.4e} (exact {p:.4e})", hits / n);
                assert!((hits / n - p).abs() < 5.0 * se, "|z|>{k}: {hits}");
            }
            // Beyond the base strip only the tail algorithm can land: it must be used.
            assert!(z.iter().any(|x| x.abs() > ZIG_R));
        }
    }

    /// Pearson correlation at lags 1–7 (other lanes, same step), 8 (same lane, next draw), 9
    /// and 4096 (same lane, next block): each |r| < 5/√n (false-alarm rate 5.7e-7 per lag).
    #[test]
    fn no_correlation_between_consecutive_outputs_lanes_or_blocks() {
        let z = draws(7);
        let n = z.len();
        let mean = z.iter().sum::<f64>() / n as f64;
        for lag in [1, 2, 3, 4, 5, 6, 7, 8, 9, 4096] {
            let (a, b) = (&z[..n - lag], &z[lag..]);
            let m = a.len() as f64;
            let cov = a
                .iter()
                .zip(b)
                .map(|(x, y)| (x - mean) * (y - mean))
                .sum::<f64>()
                / m;
            let var = z.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
            let r = cov / var;
            assert!(r.abs() < 5.0 / m.sqrt(), "lag {lag}: r = {r}");
        }
        // And between two keys read side by side.
        let w = draws(8);
        let r = z.iter().zip(&w).map(|(x, y)| x * y).sum::<f64>() / n as f64;
        assert!(r.abs() < 5.0 / (n as f64).sqrt(), "keys: r = {r}");
    }
}
