"""Objects, per-object depths, depth sentences, scene captions and caption files."""

import cv2
import numpy as np
import pytest

from ed_jax.errors import InputError
from ed_jax.text import (
    CaptionFiles,
    SceneCaptioner,
    depth_sentences,
    describe_objects,
    describe_scene,
    load_tokenizer,
    ordinal,
    segment_objects,
)

ROAD, SIDEWALK, BUILDING, VEGETATION, SKY = 7, 8, 11, 21, 23
PERSON, CAR, TRUCK = 24, 26, 27


def synthetic_scene():
    """48 x 96 street: sky, trees on the right, road; 3 cars left, 1 truck ahead, 1 person right.

    Returns labels, instances, depth (metres) and the true depth of each instance.
    """
    height, width = 48, 96
    labels = np.full((height, width), SKY, np.uint8)
    labels[24:, :] = ROAD
    labels[8:24, 72:] = VEGETATION
    instances = np.zeros((height, width), np.int32)
    depth = np.zeros((height, width), np.float32)
    depth[24:, :] = np.linspace(30.0, 3.0, height - 24)[:, None]  # road: farther near the top
    # (instance id, class, rows, cols, true depth in metres); the truck is touching car 3.
    boxes = [
        (1, CAR, (26, 34), (2, 12), 14.0),
        (2, CAR, (26, 34), (14, 24), 6.25),
        (3, CAR, (20, 30), (26, 34), 22.25),
        (4, TRUCK, (18, 30), (34, 60), 9.0),
        (5, PERSON, (20, 30), (80, 86), 3.4),
    ]
    truth = {}
    rng = np.random.default_rng(0)
    for instance_id, class_id, (r0, r1), (c0, c1), d in boxes:
        labels[r0:r1, c0:c1] = class_id
        instances[r0:r1, c0:c1] = instance_id
        depth[r0:r1, c0:c1] = d + rng.normal(0.0, 0.05, (r1 - r0, c1 - c0))
        # A few boundary pixels that see the far background: the median ignores them.
        depth[r0, c0 : c0 + 3] = 79.0
        truth[instance_id] = d
    depth[27, 5] = 0.0  # an invalid pixel inside car 1
    return labels, instances, depth, truth


def test_ordinals():
    numbers = [1, 2, 3, 4, 11, 12, 13, 21, 22, 23, 101, 111, 112, 113, 1001]
    expected = "1st 2nd 3rd 4th 11th 12th 13th 21st 22nd 23rd 101st 111th 112th 113th 1001st"
    assert [ordinal(n) for n in numbers] == expected.split()
    with pytest.raises(ValueError, match="number"):
        ordinal(-1)
    with pytest.raises(ValueError, match="number"):
        ordinal(2.5)


def test_depth_sentences_list_objects_in_true_depth_order():
    labels, instances, depth, truth = synthetic_scene()
    objects = describe_objects(depth, labels, instances, min_pixels=10)
    true_order = sorted(truth, key=truth.get)
    assert [obj.region.instance_id for obj in objects] == true_order
    assert [obj.rank for obj in objects] == [1, 2, 3, 4, 5]
    for obj in objects:
        assert obj.depth == pytest.approx(truth[obj.region.instance_id], abs=0.05)
    car_1 = next(obj for obj in objects if obj.region.instance_id == 1)
    assert (car_1.pixel_count, car_1.valid_pixel_count) == (80, 79)

    sentences = depth_sentences(objects)
    assert sentences[0] == (
        "This object seems to be 3.4 m away and ranks as the 1st farthest in distance."
    )
    assert [s.split(" ranks as the ")[1].split()[0] for s in sentences] == [
        "1st",
        "2nd",
        "3rd",
        "4th",
        "5th",
    ]
    named = depth_sentences(objects, name_class=True, decimals=0)
    assert named[1] == "The car seems to be 6 m away and ranks as the 2nd farthest in distance."
    assert named[2].startswith("The truck seems to be 9 m")
    # Order of the input list does not matter: sentences follow the ranks.
    assert depth_sentences(objects[::-1]) == sentences


def test_mean_is_pulled_by_boundary_pixels_median_is_not():
    labels, instances, depth, truth = synthetic_scene()
    median = describe_objects(depth, labels, instances, min_pixels=10)
    mean = describe_objects(depth, labels, instances, min_pixels=10, statistic="mean")
    person_median = next(o for o in median if o.class_id == PERSON).depth
    person_mean = next(o for o in mean if o.class_id == PERSON).depth
    assert person_median == pytest.approx(truth[5], abs=0.05)
    assert person_mean > truth[5] + 2.0  # 3 of 60 pixels at 79 m
    capped = describe_objects(depth, labels, instances, min_pixels=10, max_depth=8.0)
    assert max(o.depth for o in capped) == 8.0


def test_connected_components_without_instances():
    labels, instances, depth, _ = synthetic_scene()
    region_map, regions = segment_objects(labels, min_pixels=10)
    # Cars 2 and 3 are separate; car 3 touches the truck but they differ in class.
    by_class = sorted((r.class_name, r.pixel_count) for r in regions)
    assert by_class == [("car", 80), ("car", 80), ("car", 80), ("person", 60), ("truck", 312)]
    assert all(r.instance_id == 0 for r in regions)
    for region in regions:
        assert (region_map == region.region_id).sum() == region.pixel_count
    # Two touching cars: one component, but two objects with an instance map.
    labels[26:34, 12:14] = CAR
    instances[26:34, 12:14] = 1
    _, merged = segment_objects(labels, min_pixels=10)
    _, split = segment_objects(labels, instances, min_pixels=10)
    assert sum(r.class_id == CAR for r in merged) == 2
    assert sum(r.class_id == CAR for r in split) == 3
    # The minimum size drops small objects.
    _, small = segment_objects(labels, instances, min_pixels=70)
    assert sorted(r.class_name for r in small) == ["car", "car", "car", "truck"]
    _, large = segment_objects(labels, instances, min_pixels=1, min_fraction=0.02)  # >= 93 px
    # Only the truck (312 px) and car 1, grown to 96 px above, reach 93 px.
    assert [(r.class_name, r.pixel_count) for r in large] == [("car", 96), ("truck", 312)]
    with pytest.raises(ValueError, match="min_fraction"):
        segment_objects(labels, min_fraction=1.5)
    # Objects without any valid depth have no distance and are left out.
    depth[20:30, 80:86] = 0.0
    assert PERSON not in [
        o.class_id for o in describe_objects(depth, labels, instances, min_pixels=10)
    ]


def test_object_class_pixels_without_instance_fall_back_to_components():
    labels, instances, depth, truth = synthetic_scene()
    instances[instances == 4] = 0  # the truck has no instance id
    objects = describe_objects(depth, labels, instances, min_pixels=10)
    truck = next(o for o in objects if o.class_id == TRUCK)
    assert truck.region.instance_id == 0 and truck.depth == pytest.approx(truth[4], abs=0.05)
    assert len(objects) == 5


def test_bad_inputs_raise_value_error():
    labels, instances, depth, _ = synthetic_scene()
    with pytest.raises(ValueError, match="depth must be \\[H, W\\]"):
        describe_objects(depth[:10], labels)
    bad = depth.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        describe_objects(bad, labels)
    with pytest.raises(ValueError, match="labels must be a single"):
        segment_objects(labels[None])
    with pytest.raises(ValueError, match="instances must have the labels' shape"):
        segment_objects(labels, instances[:5])
    with pytest.raises(ValueError, match="integer ids"):
        segment_objects(labels.astype(np.float32))
    with pytest.raises(ValueError, match="statistic"):
        describe_objects(depth, labels, statistic="mode")
    with pytest.raises(ValueError, match="min_pixels"):
        segment_objects(labels, min_pixels=0)
    with pytest.raises(ValueError, match="label_id"):
        segment_objects(labels, object_classes=(99,))


def test_scene_caption_counts_and_places_objects():
    labels, instances, _, _ = synthetic_scene()
    captioner = SceneCaptioner(min_pixels=10)
    assert captioner.caption(labels, instances) == (
        "A road with three cars on the left, a person on the right, a truck ahead "
        "and trees on the right."
    )
    assert captioner.caption_example({"labels": labels, "instances": instances}).startswith(
        "A road with three cars"
    )
    labels[:, :48][labels[:, :48] == SKY] = BUILDING
    labels[:, 48:][labels[:, 48:] == VEGETATION] = BUILDING
    caption = SceneCaptioner(min_pixels=10, max_object_phrases=1).caption(labels, instances)
    assert caption == "A road with three cars on the left and buildings on both sides."
    empty = np.full((16, 16), SIDEWALK, np.uint8)
    assert SceneCaptioner().caption(empty) == "A sidewalk."
    assert SceneCaptioner().caption(np.full((8, 8), SKY, np.uint8)) == "A scene."
    many = np.full((20, 200), ROAD, np.uint8)
    for k in range(13):
        many[5:10, 15 * k : 15 * k + 10] = CAR
    assert SceneCaptioner(min_pixels=5).caption(many) == (
        "A road with five cars on the left, four cars ahead and four cars on the right."
    )
    with pytest.raises(ValueError, match="labels"):
        SceneCaptioner().caption_example({})


def test_caption_files_mirror_the_image_tree(tmp_path):
    images = tmp_path / "images"
    files = CaptionFiles(tmp_path / "captions", image_root=images)
    relative = "2011_09_26/drive_0001_sync/image_02/data/0000000005.png"
    assert files.caption_path(relative) == tmp_path / "captions" / relative.replace(".png", ".txt")
    written = files.write(images / relative, "a car parked on the side of the road")
    assert written.read_text() == "a car parked on the side of the road\n"
    assert files.caption(relative) == "a car parked on the side of the road."
    written.write_text("a street with cars\n\n  two   people walking.\n")
    assert files.caption(images / relative) == "a street with cars. two people walking."
    assert files.caption_example({"image_path": relative.encode()}) == files.caption(relative)
    with pytest.raises(InputError, match="0000000006.txt"):
        files.caption(relative.replace("05.png", "06.png"))
    with pytest.raises(ValueError, match="not under image_root"):
        files.caption(tmp_path / "elsewhere" / "x.png")
    with pytest.raises(ValueError, match="leave the tree"):
        files.caption("../x.png")
    with pytest.raises(ValueError, match="no image_root"):
        CaptionFiles(tmp_path).caption(images / relative)


def test_real_kitti_frame_objects_and_caption(kitti_samples):
    labels = cv2.imread(
        str(kitti_samples / "labels_espnetv2/depth_annotated/rgb/0000000005.png"),
        cv2.IMREAD_UNCHANGED,
    )
    depth = (
        cv2.imread(
            str(kitti_samples / "depth_annotated/depth/0000000005.png"), cv2.IMREAD_UNCHANGED
        )
        / 256.0
    )
    objects = describe_objects(depth, labels)
    assert len(objects) >= 5
    depths = [o.depth for o in objects]
    assert depths == sorted(depths) and 3.0 < depths[0] and depths[-1] <= 80.0
    assert {o.class_name for o in objects} >= {"car", "person"}
    # The largest car (the one on the left) is its pixels' median LiDAR depth.
    car = max((o for o in objects if o.class_name == "car"), key=lambda o: o.pixel_count)
    assert car.region.centroid[0] < labels.shape[1] / 3
    caption = SceneCaptioner().caption(labels)
    assert caption.startswith("A road with ") and "cars on the left" in caption

    semantic = cv2.imread(
        str(kitti_samples / "semantics/training/semantic/000000_10.png"), cv2.IMREAD_UNCHANGED
    )
    instance = cv2.imread(
        str(kitti_samples / "semantics/training/instance/000000_10.png"), cv2.IMREAD_UNCHANGED
    )
    _, with_instances = segment_objects(semantic, instance)
    _, components = segment_objects(semantic)
    # Adjacent parked cars merge into components; the instance map separates them.
    assert sum(r.class_id == CAR for r in with_instances) > sum(
        r.class_id == CAR for r in components
    )
    assert all((r.instance_id >> 8) == r.class_id for r in with_instances)


def test_grouped_median_and_mean_match_numpy_per_object():
    rng = np.random.default_rng(4)
    labels = rng.choice([CAR, PERSON, ROAD], size=(40, 40), p=[0.4, 0.2, 0.4]).astype(np.uint8)
    depth = rng.uniform(0.0, 60.0, (40, 40)).astype(np.float32)
    depth[rng.random((40, 40)) < 0.3] = 0.0
    region_map, regions = segment_objects(labels, min_pixels=3, connectivity=4)
    for statistic, reference in (("median", np.median), ("mean", np.mean)):
        objects = describe_objects(
            depth, labels, statistic=statistic, segmentation=(region_map, regions)
        )
        assert len(objects) >= 5
        for obj in objects:
            values = depth[region_map == obj.region.region_id]
            values = values[values > 0]
            assert obj.valid_pixel_count == values.size
            assert obj.depth == pytest.approx(float(reference(values)), rel=1e-6)


def test_describe_scene_puts_it_together():
    labels, instances, depth, truth = synthetic_scene()
    tokenizer = load_tokenizer()
    scene = describe_scene(depth, labels, instances, captioner=SceneCaptioner(min_pixels=10))
    assert scene.caption == SceneCaptioner(min_pixels=10).caption(labels, instances)
    assert [o.region.instance_id for o in scene.objects] == sorted(truth, key=truth.get)
    assert scene.sentences == depth_sentences(scene.objects)
    assert scene.depth_text == " ".join(scene.sentences)
    assert scene.combined.startswith(scene.caption + " " + scene.sentences[0])
    assert tokenizer.count_tokens(scene.combined) <= 77
    given = describe_scene(depth, labels, instances, caption="A street.", use_depth=False)
    assert given.combined == "A street."


def test_real_kitti_depth_sentences_from_embodied_scene_depth(kitti_samples):
    from ed_jax.embodied import embodied_depth_stages
    from ed_jax.geometry import plane_from_height_pitch_roll, read_kitti_raw_calibration

    drive = "raw/2011_09_26/2011_09_26_drive_0023_sync"
    labels = cv2.imread(
        str(kitti_samples / "labels_espnetv2" / drive / "image_02/data/0000000001.png"),
        cv2.IMREAD_UNCHANGED,
    )
    lidar = (
        cv2.imread(
            str(kitti_samples / drive / "proj_depth/velodyne_raw/image_02/0000000001.png"),
            cv2.IMREAD_UNCHANGED,
        )
        / 256.0
    )
    calibration = read_kitti_raw_calibration(kitti_samples / "raw/2011_09_26")
    normal, offset = plane_from_height_pitch_roll(1.65)
    stages = embodied_depth_stages(
        np.asarray(calibration.K), np.asarray(normal), float(offset), labels
    )
    scene = describe_scene(stages.scene, labels, tokenizer=load_tokenizer())
    assert [o.rank for o in scene.objects] == list(range(1, len(scene.objects) + 1))
    assert all(o.class_id in (24, 25, 26, 27, 28, 29, 30, 31, 32, 33) for o in scene.objects)
    # The big car beside the camera: its embodied distance agrees with the LiDAR's.
    car = max(scene.objects, key=lambda o: o.pixel_count)
    with_lidar = describe_objects(lidar, labels, segmentation=SceneCaptioner().segment(labels))
    car_lidar = next(o for o in with_lidar if o.region.region_id == car.region.region_id)
    assert car_lidar.valid_pixel_count > 1000
    assert car.depth == pytest.approx(car_lidar.depth, rel=0.2)
    assert scene.combined.startswith(scene.caption + " This object seems to be ")
