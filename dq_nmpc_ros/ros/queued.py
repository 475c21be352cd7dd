"""Take a subscription's queued message outside the executor's turn (rclpy's own take).

rclpy's executor runs ready timers before ready subscriptions, and takes one message per
subscription per wait. A node whose timer must see the newest message first (the sim's tick
and its command) or that must keep up with a fast topic (the bag recorder) takes it here.
"""


def take_queued(subscription):
    """The next queued message of ``subscription`` (a message, or bytes if raw), or None.

    None too when the subscription is None or already destroyed (at shutdown).
    """
    if subscription is None:
        return None
    try:
        with subscription.handle:
            taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
    except Exception:  # noqa: BLE001 - InvalidHandle and its kin: destroyed, nothing to take
        return None
    return None if taken is None else taken[0]
