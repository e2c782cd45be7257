//! Debug-utils messenger: validation errors and validation-type warnings are collected in the
//! context's sink, each with the thread it was raised on (the layer calls back on the thread
//! that made the offending call, a driver may call back on its own threads), so the submit that
//! follows, or a test, can turn them into an error.
//!
//! Who gets a message: the thread that raised it, if that thread uses the context (it has made
//! a call through vksplat that checks validation: a recorder, a pipeline, a check); otherwise
//! (a driver's thread, an application thread making raw calls on the context's device) the next
//! thread that checks. So no message is lost, and tests running side by side on one context
//! keep their own.

use std::collections::HashSet;
use std::ffi::{c_void, CStr};
use std::sync::Mutex;
use std::thread::ThreadId;

use ash::vk;

use crate::error::{Result, VkResultExt};

/// The messages of one messenger and the threads that use its context.
#[derive(Default)]
pub(crate) struct Sink {
    messages: Mutex<Vec<(ThreadId, String)>>,
    users: Mutex<HashSet<ThreadId>>,
}

impl Sink {
    fn push(&self, line: String) {
        let me = std::thread::current().id();
        self.messages.lock().unwrap_or_else(|p| p.into_inner()).push((me, line));
    }

    /// Marks the calling thread as one that checks its own messages.
    pub(crate) fn register_current_thread(&self) {
        let me = std::thread::current().id();
        self.users.lock().unwrap_or_else(|p| p.into_inner()).insert(me);
    }

    /// The calling thread's messages and every message of a thread that never checks.
    pub(crate) fn take_for_current_thread(&self) -> Vec<String> {
        let me = std::thread::current().id();
        let users = {
            let mut users = self.users.lock().unwrap_or_else(|p| p.into_inner());
            users.insert(me);
            users.clone()
        };
        let mut messages = self.messages.lock().unwrap_or_else(|p| p.into_inner());
        let (mine, others): (Vec<_>, Vec<_>) =
            messages.drain(..).partition(|(tid, _)| *tid == me || !users.contains(tid));
        *messages = others;
        mine.into_iter().map(|(_, line)| line).collect()
    }
}

unsafe extern "system" fn callback(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    kind: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    user: *mut c_void,
) -> vk::Bool32 {
    let is_error = severity.contains(vk::DebugUtilsMessageSeverityFlagsEXT::ERROR);
    let is_validation_warning = severity.contains(vk::DebugUtilsMessageSeverityFlagsEXT::WARNING)
        && kind.contains(vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION);
    if !(is_error || is_validation_warning) {
        return vk::FALSE;
    }
    // SAFETY: the layer passes a valid callback-data struct whose strings live for the call.
    let text = unsafe {
        if data.is_null() || (*data).p_message.is_null() {
            "<no message>".to_string()
        } else {
            CStr::from_ptr((*data).p_message).to_string_lossy().into_owned()
        }
    };
    let line = format!("[{severity:?} {kind:?}] {text}");
    if std::env::var_os("VKSPLAT_VALIDATION_PRINT").is_some() {
        eprintln!("{line}");
    }
    if !user.is_null() {
        // SAFETY: `user` is the messenger's boxed sink, which outlives the messenger (it is
        // dropped after vkDestroyDebugUtilsMessengerEXT returns) and is only used through `&`.
        let sink = unsafe { &*(user as *const Sink) };
        sink.push(line);
    }
    vk::FALSE
}

pub(crate) struct DebugMessenger {
    loader: ash::ext::debug_utils::Instance,
    messenger: vk::DebugUtilsMessengerEXT,
    /// Boxed so its address, handed to the layer as user data, never moves.
    sink: Box<Sink>,
}

impl DebugMessenger {
    pub(crate) fn new(entry: &ash::Entry, instance: &ash::Instance) -> Result<Self> {
        let loader = ash::ext::debug_utils::Instance::new(entry, instance);
        let sink = Box::<Sink>::default();
        let info = vk::DebugUtilsMessengerCreateInfoEXT::default()
            .message_severity(
                vk::DebugUtilsMessageSeverityFlagsEXT::WARNING | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR,
            )
            .message_type(
                vk::DebugUtilsMessageTypeFlagsEXT::GENERAL
                    | vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION
                    | vk::DebugUtilsMessageTypeFlagsEXT::PERFORMANCE,
            )
            .pfn_user_callback(Some(callback))
            .user_data(&*sink as *const Sink as *mut c_void);
        // SAFETY: instance was created with VK_EXT_debug_utils enabled.
        let messenger =
            unsafe { loader.create_debug_utils_messenger(&info, None) }.vk_ctx("vkCreateDebugUtilsMessengerEXT")?;
        Ok(Self { loader, messenger, sink })
    }
}

impl DebugMessenger {
    pub(crate) fn sink(&self) -> &Sink {
        &self.sink
    }
}

impl Drop for DebugMessenger {
    fn drop(&mut self) {
        // SAFETY: created by `new` on an instance that is still alive (Context drops us first).
        unsafe { self.loader.destroy_debug_utils_messenger(self.messenger, None) };
    }
}
