"""Flip augmentation: forbidden with IMU terms (the IMU motion is not mirrored); the mirror rule is right.

DESIGN.md section 6, pitfall 3: the original flipped images but kept the unflipped IMU motion. Here
the trainer turns flips off whenever an IMU term is on, and :func:`mirror_motion` (``M T M``) is
the motion that matches flipped images (used for the GT motions of flipped samples).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from dynadepth_core.data.sample import GroundTruth, ImuIntervalBatch, Sample
from dynadepth_core.geometry.so3 import make_transform, so3_exp
from dynadepth_core.geometry.warp import inverse_warp
from dynadepth_core.losses import photometric_term
from dynadepth_core.training.config import config_from_dict
from dynadepth_core.training.data import augment, flip_batch, mirror_motion

H, W = 48, 96


def _scene() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Source image, a target rendered from it with a lateral+yaw motion, target depth, K."""
    g = torch.Generator().manual_seed(0)
    src = F.interpolate(torch.rand(1, 3, H // 4, W // 4, generator=g), (H, W), mode="bicubic").clamp(0, 1)
    depth = 6.0 + 4.0 * torch.linspace(0, 1, W).expand(1, 1, H, W)  # a slanted wall, not symmetric
    K = torch.tensor([[[50.0, 0.0, 47.5], [0.0, 50.0, 23.5], [0.0, 0.0, 1.0]]])
    T_src_tgt = make_transform(so3_exp(torch.tensor([[0.0, 0.03, 0.01]])), torch.tensor([[0.3, 0.0, 0.5]]))
    tgt, _ = inverse_warp(src, depth, T_src_tgt, K)
    return src, tgt, depth, K, T_src_tgt  # type: ignore[return-value]


def _loss(src: torch.Tensor, tgt: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, T: torch.Tensor) -> float:
    warped, valid = inverse_warp(src, depth, T, K)
    return float(photometric_term(tgt, [warped], [valid], None)[0])


def test_mirrored_motion_matches_flipped_images_and_the_unmirrored_one_does_not() -> None:
    src, tgt, depth, K, T = _scene()
    assert _loss(src, tgt, depth, K, T) < 0.01
    K_f = K.clone()
    K_f[0, 0, 2] = (W - 1) - K[0, 0, 2]
    src_f, tgt_f, depth_f = src.flip(-1), tgt.flip(-1), depth.flip(-1)
    right = _loss(src_f, tgt_f, depth_f, K_f, mirror_motion(T))
    wrong = _loss(src_f, tgt_f, depth_f, K_f, T)  # the original code's flipped images + unflipped motion
    assert right < 0.01
    assert wrong > 5 * right + 0.02
    m = mirror_motion(T)
    assert float(m[0, 0, 3]) == -float(T[0, 0, 3]) and float(m[0, 2, 3]) == float(T[0, 2, 3])


def test_flips_are_off_while_imu_terms_are_on() -> None:
    dynadepth = config_from_dict({"data": {"flip_prob": 1.0}})
    assert dynadepth.effective_flip_prob() == 0.0
    for one_term in ({"imu_photo": True, "consistency": False}, {"imu_photo": False, "consistency": True}):
        cfg = config_from_dict({"data": {"flip_prob": 1.0}, "method": {**one_term, "vg": False}})
        assert cfg.effective_flip_prob() == 0.0
    vision = config_from_dict(
        {
            "data": {"flip_prob": 1.0},
            "method": {"imu_photo": False, "consistency": False, "use_ekf": False, "vg": False},
        }
    )
    assert vision.effective_flip_prob() == 1.0


def _interval(b: int, n: int = 5) -> ImuIntervalBatch:
    return ImuIntervalBatch(
        torch.arange(n).expand(b, n).clone(), torch.rand(b, n, 3), torch.rand(b, n, 3),
        torch.ones(b, n, dtype=torch.bool),
        torch.eye(3).expand(b, 3, 3), torch.rand(b, 3), torch.rand(b, 3), torch.full((b,), 0.1), torch.zeros(b, 9, 9),
    )


def test_augment_flips_images_intrinsics_and_gt_motion_together() -> None:
    imgs = torch.rand(2, 3, 3, H, W)
    K = torch.tensor([[50.0, 0.0, 40.0], [0.0, 50.0, 23.5], [0.0, 0.0, 1.0]]).expand(2, 3, 3).clone()
    T = torch.eye(4).expand(2, 4, 4).clone()
    T[:, 0, 3] = 1.0
    depth = torch.rand(2, 1, H, W)
    batch = Sample(
        images=imgs, K=K, T_cb=torch.eye(4).expand(2, 4, 4), fwd_c=torch.tensor([0.0, 0.0, 1.0]).expand(2, 3),
        stamps_ns=torch.zeros(2, 3, dtype=torch.int64), frame_index=torch.tensor([[0, 1, 2], [1, 2, 3]]),
        bag_index=torch.zeros(2, dtype=torch.int64), prev=_interval(2), next=_interval(2),
        gt=GroundTruth(depth=depth, T_ck_ck1=T),
    )
    out, net_in = augment(batch, torch.Generator().manual_seed(0), flip_prob=0.0, jitter=False)
    assert torch.equal(out.images, imgs) and torch.equal(net_in, imgs)
    flipped = flip_batch(batch, torch.tensor([True, False]))
    assert torch.equal(flipped.images[0], imgs[0].flip(-1)) and torch.equal(flipped.images[1], imgs[1])
    assert float(flipped.K[0, 0, 2]) == W - 1 - 40.0 and float(flipped.K[1, 0, 2]) == 40.0
    assert float(flipped.gt.T_ck_ck1[0, 0, 3]) == -1.0 and float(flipped.gt.T_ck_ck1[1, 0, 3]) == 1.0
    assert flipped.gt.T_ck_ckm1 is None  # absent parts stay absent
    assert torch.equal(flipped.gt.depth[0], depth[0].flip(-1)) and torch.equal(flipped.gt.depth[1], depth[1])
    assert flipped.next is batch.next and torch.equal(batch.images, imgs)  # IMU untouched, input not modified
    _, jittered = augment(batch, torch.Generator().manual_seed(0), flip_prob=0.0, jitter=True)
    assert not torch.equal(jittered, imgs) and float(jittered.min()) >= 0.0 and float(jittered.max()) <= 1.0


def test_occluders_go_on_the_network_inputs_only_one_frame_at_a_time() -> None:
    from dynadepth_core.training.data import occlude

    imgs = torch.rand(4, 3, 3, 48, 64)
    K = torch.tensor([[50.0, 0.0, 32.0], [0.0, 50.0, 24.0], [0.0, 0.0, 1.0]]).expand(4, 3, 3).clone()
    batch = Sample(
        images=imgs, K=K, T_cb=torch.eye(4).expand(4, 4, 4), fwd_c=torch.tensor([0.0, 0.0, 1.0]).expand(4, 3),
        stamps_ns=torch.zeros(4, 3, dtype=torch.int64), frame_index=torch.arange(12).view(4, 3),
        bag_index=torch.zeros(4, dtype=torch.int64), prev=_interval(4), next=_interval(4),
    )
    out, net_in = augment(batch, torch.Generator().manual_seed(1), flip_prob=0.0, jitter=False, occlusion_prob=1.0)
    assert torch.equal(out.images, imgs)  # the losses see the original frames
    changed = (net_in != imgs).any(dim=2)  # (B, 3, H, W)
    per_frame = changed.flatten(2).float().mean(-1)
    assert bool((per_frame > 0.01).all())  # every frame got a rectangle at probability 1 ...
    assert not torch.equal(changed[:, 0], changed[:, 1])  # ... each frame its own
    # a changed pixel holds the rectangle's flat colour: within a frame, few distinct colours
    i, j = 0, 0
    colours = net_in[i, j].permute(1, 2, 0)[changed[i, j]].unique(dim=0)
    assert 1 <= len(colours) <= 3
    again = occlude(imgs, torch.Generator().manual_seed(1), 1.0)
    assert torch.equal(again, occlude(imgs, torch.Generator().manual_seed(1), 1.0))  # a function of the generator
    assert torch.equal(occlude(imgs, torch.Generator().manual_seed(1), 0.0), imgs)
    # off by default: the draws of a config without it are those of before
    _, plain = augment(batch, torch.Generator().manual_seed(1), flip_prob=0.0, jitter=True)
    _, plain0 = augment(batch, torch.Generator().manual_seed(1), flip_prob=0.0, jitter=True, occlusion_prob=0.0)
    assert torch.equal(plain, plain0)


def test_pasted_occluders_come_from_other_images_and_the_mask_says_where() -> None:
    """training.data.paste_patches (loss.occlusion_invariance): every image gets at least one rectangle, the
    mask covers exactly the changed pixels' rectangles, what is pasted is texture of another image of the
    batch, the input is untouched and the draw is the generator's."""
    import torch

    from dynadepth_core.training.data import paste_patches

    imgs = torch.stack([torch.full((3, 24, 40), float(i) / 4) for i in range(4)])
    imgs[2, :, 5:9, 7:13] = 0.9  # some texture in one image
    before = imgs.clone()
    out, mask = paste_patches(imgs, torch.Generator().manual_seed(3))
    assert torch.equal(imgs, before) and out.shape == imgs.shape and mask.shape == (4, 1, 24, 40)
    for i in range(4):
        inside = mask[i, 0] > 0
        assert inside.any()
        assert torch.equal(out[i][:, ~inside], imgs[i][:, ~inside])  # untouched outside the mask
        pasted = out[i][:, inside]
        others = torch.cat([imgs[j].flatten(1) for j in range(4) if j != i], 1)
        assert all(bool((others == v[:, None]).all(0).any()) for v in pasted.T[::17])  # another image's pixels
    again, mask2 = paste_patches(imgs, torch.Generator().manual_seed(3))
    assert torch.equal(again, out) and torch.equal(mask2, mask)
